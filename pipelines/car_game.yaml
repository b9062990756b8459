# The car game of the paper's Sect. 5.1: an interaction chain hand -> joystick -> car.
# The robot learns hand -> joystick by playing with the joystick (self-play logs: hand, joystick,
# command) and joystick -> car by watching a person drive (human logs: joystick, car).
name: car_game
description: A robot hand on a joystick drives a car in a 30 Hz video game, controlled at 3 Hz.
rate_hz: 3
robot: hand
objects:
  hand:
    description: robot hand (gripper on the joystick), position-controlled
    frame: robot
    variables:
      x: {type: float, range: [-5, 5], unit: cm}
      y: {type: float, range: [-5, 5], unit: cm}
  joystick:
    description: joystick axis readings; non-linear, saturating, with a small dead zone
    variables:
      lr: {type: float, range: [-1, 1], description: left (-1) / right (+1)}
      fb: {type: float, range: [-1, 1], description: back (-1) / forward (+1)}
  car:
    description: the car on the 800x600 game screen (y down)
    frame: screen
    variables:
      x: {type: float, range: [0, 800], unit: px}
      y: {type: float, range: [0, 600], unit: px}
command:
  x: {type: float, range: [-5, 5], unit: cm, description: target hand x}
  y: {type: float, range: [-5, 5], unit: cm, description: target hand y}
interactions:
  - from: hand
    to: joystick
    always_active: true
    description: the hand holds the joystick; learned from robot self-play
    # The dead zone and the saturation are kinks a polynomial smooths over (forward RMSE 0.048 on the
    # sample logs): boosted trees step through them, a ReLU network bends at them; cross-validation
    # picks one per store (on the sample logs the network, RMSE 0.0125: out-of-fold error 3.2e-4 of
    # the outputs' variance against 4.4e-4 for the trees; over the benchmark family either, game by game). The stick reads where the hand holds it, so the model
    # sees the hand only (inputs: action). Leaves of at least 20 samples or 5 for the trees: a stick
    # whose curve turns sharply needs the finer leaves. The hand lands only near its target (learned
    # execution noise), and next to the dead zone the stick is steep: the greedy controller's inverse
    # chooses the hand target with the least expected error under that noise.
    estimator: {forward: [gradient_boosting, mlp], inverse_method: numeric, inverse_noise: expected,
                params: {forward: {inputs: action, gradient_boosting: {min_samples_leaf: [20, 5]}}}}
  - from: joystick
    to: car
    always_active: true
    description: the game moves the car by the joystick; learned by watching a person drive
simulator: ichain/CarGame-v0
sample_logs: [../sample_logs/car_game]
tasks:
  circle:
    description: a loop of radius 120 px above the start
    track: tracks/circle.csv
  square:
    description: a 250 px square with four sharp corners
    track: tracks/square.csv
  figure_eight:
    description: a self-crossing figure eight
    track: tracks/figure_eight.csv
  reach_corner:
    description: drive the car from the screen centre into the top-right corner (ichain plan --method collapsed)
    region: {car: {x: [640, 800], y: [0, 120]}}
    step_cost: 1
    discount: 0.9
    bins: {command.x: 5, command.y: 5, hand.x: 10, hand.y: 10, joystick.lr: 10, joystick.fb: 10, car.x: 20, car.y: 15}
    max_steps: 60
