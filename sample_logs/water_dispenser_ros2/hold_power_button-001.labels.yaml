# Hand labels of hold_power_button-001.mcap: half-open [start, end) in seconds from the log's first message
format: ichain-labels/1
time: relative
edges:
  hand/power_button:
  - [8.0, 22.0]
  - [24.0, 27.0]
  - [29.0, 33.0]
  - [34.0, 37.0]
  - [38.0, 40.0]
  - [45.0, 55.0]
  - [59.0, 64.0]
  - [65.0, 69.0]
  - [70.0, 74.0]
  - [75.0, 79.0]
  - [82.0, 96.0]
  power_button/tank:
  - [9.0, 21.0]
  - [46.0, 55.0]
  - [83.0, 96.0]
