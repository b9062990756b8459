# Hand labels of pour_into_tank-001.mcap: half-open [start, end) in seconds from the log's first message
format: ichain-labels/1
time: relative
edges:
  hand/cup:
  - [13.0, 103.0]
  cup/tank:
  - [26.0, 29.0]
  - [30.0, 45.0]
  - [47.0, 58.0]
  - [59.0, 62.0]
  - [63.0, 74.0]
  - [76.0, 91.0]
