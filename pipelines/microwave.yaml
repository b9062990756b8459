# The microwave oven of the paper's Sect. 4 (Fig. 3): an interaction graph. The robot is shown short,
# unordered skills (open and close the door, put food in and take it out, work the on/off button,
# turn the power knob, carry the food) and must assemble them into a task it never saw whole.
name: microwave
description: A robot hand heats food in a microwave oven with a door, an on/off button and a power level knob.
rate_hz: 1
robot: hand
objects:
  hand:
    description: robot hand; position, wrist roll and gripper
    frame: robot
    variables:
      x: {type: float, range: [0.2, 0.8], unit: m}
      y: {type: float, range: [-0.4, 0.4], unit: m}
      z: {type: float, range: [0.0, 0.5], unit: m}
      theta: {type: float, range: [0.0, 2.0], unit: rad, description: "wrist roll, for turning the knob"}
      closed: {type: bool, description: fingers closed}
  door:
    description: the oven door, hinged on the cavity's left edge; turned by its handle bar
    frame: robot
    place: [0.52, 0.25, 0.15]
    variables:
      angle: {type: float, range: [0.0, 1.6], unit: rad, description: 0 shut (<= 0.05 counts as shut)}
  button:
    description: the on/off button; pushed in past 3 px it starts or stops the oven
    frame: robot
    place: [0.53, -0.04, 0.20]
    variables:
      depression: {type: int, range: [0, 6], unit: px}
      running: {type: bool, description: the oven is on}
  knob:
    description: the power level knob, turned by the gripping hand's wrist roll (0.3 rad a level)
    frame: robot
    place: [0.52, -0.04, 0.10]
    variables:
      level: {type: int, range: [0, 5]}
  food:
    description: a bowl of food, tracked by a camera (position in the robot frame, with noise)
    frame: robot
    variables:
      x: {type: float, range: [0.2, 0.8], unit: m}
      y: {type: float, range: [-0.4, 0.4], unit: m}
      z: {type: float, range: [0.0, 0.5], unit: m}
      temp: {type: float, range: [0, 1], description: "normalised temperature (0 = cold from the fridge, 1 = piping hot)"}
command:
  x: {type: float, range: [0.2, 0.8], unit: m}
  y: {type: float, range: [-0.4, 0.4], unit: m}
  z: {type: float, range: [0.0, 0.5], unit: m}
  theta: {type: float, range: [0.0, 2.0], unit: rad}
  closed: {type: bool}
interactions:
  - {from: hand, to: door, description: "the closed hand grips the handle bar; the door follows it round the hinge"}
  # Coming off the button is a few dozen events a log set, straight back past the depth band or
  # sideways out of the 2 cm disc: thresholds a decision tree finds, where a polynomial fitted to so
  # few leans on the depression (a pressing hand stays, a hand already easing off has 0). The toggle
  # (running flips when the depth crosses 3 px) is a threshold too: a polynomial forward model keeps
  # running as it was.
  - {from: hand, to: button, description: "the hand on the button pushes it in by its depth; past 3 px toggles on/off",
     estimator: {forward: decision_tree, deactivation: decision_tree}}
  - {from: hand, to: knob, description: "the closed hand grips the knob's bar (wrist aligned); the level follows the roll"}
  - {from: hand, to: food, description: "grasped while inside the closed hand, released when it opens"}
  # The oven parts' edges are active on a conjunction of thresholds (food in the cavity's box, door
  # shut, oven running, level above 0): a decision tree's shape. A polynomial boundary fitted to a
  # dozen switches leans on the food's temperature, which plays no part in them.
  - {from: door, to: food, description: "while the food is in the cavity and the door shut (open, it stops the heating)",
     estimator: {activation: decision_tree, deactivation: decision_tree}}
  # Its switches off come from two causes (the oven stopped, the food taken out), and a tree fitted
  # to their few examples splits on where the food stands in each log; nearest neighbours do not.
  - {from: button, to: food, description: "while the food is in the cavity and the oven running",
     estimator: {activation: decision_tree, deactivation: knn}}
  - {from: knob, to: food, description: "while the food is in the cavity and the power level above 0: 1/300 per second per level",
     estimator: {activation: decision_tree, deactivation: decision_tree}}
simulator: ichain/Microwave-v0
sample_logs: [../sample_logs/microwave]
tasks:
  heat_food:
    description: cold food on the table, the oven shut and off; hot food back where it started, the oven shut and off, hand open
    initial:
      food: {temp: 0.0}
      door: {angle: 0.0}
      button: {running: false}
      knob: {level: 0}
    goal:
      - food.temp >= 0.8
      - door.angle <= 0.05
      - button.running == false
      - hand.closed == false
    return_to_start: [food.x, food.y, food.z]
    tolerance: 0.03
    max_steps: 1000
  set_power:
    description: the power level knob turned from 0 to at least 3, the hand open at the end
    initial:
      knob: {level: 0}
      door: {angle: 0.0}
      button: {running: false}
    randomise:   # per seed: where the hand starts (robot frame, m)
      hand: {x: [0.30, 0.42], y: [-0.15, 0.05], z: [0.20, 0.30]}
    goal:
      - knob.level >= 3
      - hand.closed == false
    max_steps: 200
    subgraph: [hand, knob]   # --method collapsed: solved over hand -> knob
    discount: 0.95
