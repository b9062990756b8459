# Hand labels of press_dispense-001.mcap: half-open [start, end) in seconds from the log's first message
format: ichain-labels/1
time: relative
edges:
  hand/cup:
  - [14.0, 18.0]
  - [23.0, 25.0]
  hand/dispense_button:
  - [39.0, 42.0]
  - [44.0, 47.0]
  - [49.0, 51.0]
  - [53.0, 56.0]
  - [60.0, 64.0]
  - [65.0, 69.0]
  - [71.0, 74.0]
  - [76.0, 78.0]
  - [82.0, 85.0]
  - [91.0, 93.0]
  - [100.0, 104.0]
  - [109.0, 123.0]
  dispense_button/tank:
  - [83.0, 85.0]
  - [92.0, 93.0]
  - [101.0, 103.0]
  - [110.0, 122.0]
  tank/cup:
  - [0.0, 16.0]
  - [17.0, 131.0]
