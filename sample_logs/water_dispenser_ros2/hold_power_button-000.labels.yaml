# Hand labels of hold_power_button-000.mcap: half-open [start, end) in seconds from the log's first message
format: ichain-labels/1
time: relative
edges:
  hand/power_button:
  - [7.0, 10.0]
  - [11.0, 15.0]
  - [16.0, 19.0]
  - [21.0, 25.0]
  - [32.0, 36.0]
  - [40.0, 51.0]
  - [57.0, 66.0]
  - [69.0, 71.0]
  - [72.0, 75.0]
  - [76.0, 78.0]
  - [80.0, 82.0]
  - [84.0, 98.0]
  power_button/tank:
  - [33.0, 36.0]
  - [41.0, 51.0]
  - [58.0, 65.0]
  - [85.0, 97.0]
