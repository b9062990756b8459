# Hand labels of press_dispense-000.mcap: half-open [start, end) in seconds from the log's first message
format: ichain-labels/1
time: relative
edges:
  hand/cup:
  - [11.0, 18.0]
  - [21.0, 23.0]
  hand/dispense_button:
  - [38.0, 41.0]
  - [45.0, 48.0]
  - [52.0, 54.0]
  - [55.0, 59.0]
  - [60.0, 63.0]
  - [64.0, 67.0]
  - [71.0, 74.0]
  - [75.0, 78.0]
  - [80.0, 83.0]
  - [90.0, 94.0]
  - [99.0, 111.0]
  dispense_button/tank:
  - [39.0, 41.0]
  - [46.0, 48.0]
  - [91.0, 93.0]
  - [100.0, 111.0]
  tank/cup:
  - [0.0, 13.0]
  - [15.0, 16.0]
  - [17.0, 121.0]
