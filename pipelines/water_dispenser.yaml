# The hot water dispenser of the paper's Sect. 5.2: an interaction graph. The robot is shown short,
# unordered skills (carry the cup, pour into the tank, place under the spout, hold the power
# button, press dispense, return the cup) and must assemble them into a task it never saw whole.
name: water_dispenser
description: A robot hand turns a cup of cold water into a cup of hot water with a hot water dispenser.
rate_hz: 1
robot: hand
objects:
  hand:
    description: robot hand; position, tilt and gripper
    frame: robot
    variables:
      x: {type: float, range: [0.2, 0.8], unit: m}
      y: {type: float, range: [-0.4, 0.4], unit: m}
      z: {type: float, range: [0.0, 0.6], unit: m}
      theta: {type: float, range: [0.0, 2.0], unit: rad, description: tilt for pouring}
      closed: {type: bool, description: fingers closed}
  cup:
    description: the cup, tracked by a camera
    frame: camera
    variables:
      x: {type: float, range: [-0.6, 0.6], unit: m}
      y: {type: float, range: [-0.6, 0.6], unit: m}
      z: {type: float, range: [0.0, 0.8], unit: m}
      theta: {type: float, range: [0.0, 2.0], unit: rad}
      water: {type: float, range: [0, 1], description: normalised amount of water (1 = a full cup = a full tank)}
      temp: {type: float, range: [0, 1], description: normalised water temperature (1 = boiling)}
      dwater: {type: float, range: [-1, 1], description: water(t) - water(t-1)}
  power_button:
    description: heats the tank while depressed more than 3
    frame: robot
    place: [0.65, 0.02, 0.20]
    variables:
      depression: {type: int, range: [0, 6], unit: px}
  dispense_button:
    description: dispenses from the tank while depressed more than 3
    frame: robot
    place: [0.65, 0.28, 0.20]
    variables:
      depression: {type: int, range: [0, 6], unit: px}
  tank:
    description: the dispenser's water tank
    frame: robot
    place: [0.55, 0.15, 0.40]
    variables:
      water: {type: float, range: [0, 1]}
      temp: {type: float, range: [0, 1]}
      dwater: {type: float, range: [-1, 1], description: water(t) - water(t-1)}
command:
  x: {type: float, range: [0.2, 0.8], unit: m}
  y: {type: float, range: [-0.4, 0.4], unit: m}
  z: {type: float, range: [0.0, 0.6], unit: m}
  theta: {type: float, range: [0.0, 2.0], unit: rad}
  closed: {type: bool}
interactions:
  - {from: hand, to: cup, description: "grasped while inside the closed hand, released when it opens"}
  - {from: hand, to: power_button, description: the hand above the button presses it by its height,
     estimator: {forward: [polynomial, gradient_boosting], inverse: [polynomial, gradient_boosting]}}
  - {from: hand, to: dispense_button, description: the hand above the button presses it by its height,
     estimator: {forward: [polynomial, gradient_boosting], inverse: [polynomial, gradient_boosting]}}
  - {from: power_button, to: tank, description: depression > 3 heats the tank by 1/80 per second}
  - {from: dispense_button, to: tank, description: depression > 3 dispenses 1/16 of the tank per second}
  - {from: cup, to: tank, description: "pouring: while the cup is above the tank"}
  - {from: tank, to: cup, description: "dispensing: while the cup is under the spout"}
simulator: ichain/WaterDispenser-v0
sample_logs: [../sample_logs/water_dispenser]
tasks:
  hot_water:
    description: a cup of cold water in; a cup of hot water back where it started, hand open
    initial:
      cup: {water: 1.0, temp: 0.0}
      tank: {water: 0.0, temp: 0.0}
    randomise:   # per seed: where on the table the cup stands (camera frame, m) and how full it is
      cup: {x: [-0.08, 0.04], y: [-0.30, -0.10], water: [0.9, 1.0]}
    goal:
      - cup.temp >= 0.9
      - cup.water >= 0.9
      - hand.closed == false
    return_to_start: [cup.x, cup.y, cup.z]
    tolerance: 0.01
    max_steps: 1000
  heat_tank:
    description: a tank full of cold water heated by holding the power button; the hand off both buttons at the end
    initial:
      tank: {water: 1.0, temp: 0.0}
    randomise:   # per seed: where the hand starts, away from the buttons (robot frame, m)
      hand: {x: [0.30, 0.45], y: [-0.20, 0.10], z: [0.25, 0.40]}
    goal:
      - tank.temp >= 0.9
      - power_button.depression == 0
      - dispense_button.depression == 0
    max_steps: 400
    # --method collapsed: solved over hand -> power_button -> tank (the dispense button, the cup and their
    # edges left out: nothing moves them), on these grids
    subgraph: [hand, power_button, tank]
    bins: {tank.water: 4, tank.temp: 20, tank.dwater: 1}
    discount: 0.98
