# The hot water dispenser of pipelines/water_dispenser.yaml, learnt from ROS 2 bags instead of
# ichain-log/1 files: the same objects, variables, command, interactions and tasks, plus a
# `sources:` section saying where in the bags each variable's value comes from. The bags in
# sample_logs/water_dispenser_ros2 were recorded by other software (see sample_logs/ros2_bags.py);
# their hand labels are in a sidecar `<stem>.labels.yaml` beside each bag.
name: water_dispenser_ros2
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
  - {from: hand, to: power_button, description: the hand above the button presses it by its height}
  - {from: hand, to: dispense_button, description: the hand above the button presses it by its height}
  - {from: power_button, to: tank, description: depression > 3 heats the tank by 1/80 per second}
  - {from: dispense_button, to: tank, description: depression > 3 dispenses 1/16 of the tank per second}
  - {from: cup, to: tank, description: "pouring: while the cup is above the tank"}
  - {from: tank, to: cup, description: "dispensing: while the cup is under the spout"}
simulator: ichain/WaterDispenser-v0
sample_logs: [../sample_logs/water_dispenser_ros2]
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

# Where each variable comes from. Per object (and `command`), per variable:
#   topic:     the topic in the bag
#   field:     a path into the decoded message: dotted names (pose.position.x), an index
#              (data[0]) or a by-name element of a parallel array: "position[name=finger_joint]"
#              takes position[i] where name[i] == finger_joint (quote it: YAML reads [..] as a list)
#   stamp:     log (default): the message's MCAP log_time; header: its header.stamp (for sensors
#              whose messages are logged later than they were taken, like the camera here)
#   derive:    yaw | pitch | roll: an angle from a quaternion field (x, y, z, w);
#              difference: value(t) - value(t-1) on the control grid (0 at the first row)
#   scale, offset: value * scale + offset (before rounding: int variables round to the nearest integer)
#   threshold: bool variables: true when value > threshold
# Every topic is resampled onto the control grid (rate_hz) by last value at or before each grid time.
sources:
  hand:
    x: {topic: /hand/pose, field: pose.position.x}
    y: {topic: /hand/pose, field: pose.position.y}
    z: {topic: /hand/pose, field: pose.position.z}
    theta: {topic: /hand/pose, field: pose.orientation, derive: roll}     # tilt about x reaches 2 rad: beyond pitch's range
    closed: {topic: /hand/joint_states, field: "position[name=finger_joint]", threshold: 0.02}  # finger opening, m
  cup:
    x: {topic: /camera/cup_pose, field: pose.position.x, stamp: header}   # logged 40 ms after the camera saw it
    y: {topic: /camera/cup_pose, field: pose.position.y, stamp: header}
    z: {topic: /camera/cup_pose, field: pose.position.z, stamp: header}
    theta: {topic: /camera/cup_pose, field: pose.orientation, derive: roll, stamp: header}
    water: {topic: /cup/fill, field: "data[0]"}
    temp: {topic: /cup/fill, field: "data[1]"}
    dwater: {topic: /cup/fill, field: "data[0]", derive: difference}      # not published: derived from water
  power_button:
    depression: {topic: /buttons/joint_states, field: "position[name=power_button]", scale: 1000}  # m -> depression units
  dispense_button:
    depression: {topic: /buttons/joint_states, field: "position[name=dispense_button]", scale: 1000}
  tank:
    water: {topic: /tank/state, field: "data[0]"}
    temp: {topic: /tank/state, field: "data[1]"}
    dwater: {topic: /tank/state, field: "data[0]", derive: difference}
  command:                                                                # the robot's motor command
    x: {topic: /hand/target, field: pose.position.x}
    y: {topic: /hand/target, field: pose.position.y}
    z: {topic: /hand/target, field: pose.position.z}
    theta: {topic: /hand/target, field: pose.orientation, derive: roll}
    closed: {topic: /gripper/command, field: "data[0]", threshold: 0.5}
