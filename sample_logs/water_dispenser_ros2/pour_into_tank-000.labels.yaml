# Hand labels of pour_into_tank-000.mcap: half-open [start, end) in seconds from the log's first message
format: ichain-labels/1
time: relative
edges:
  hand/cup:
  - [12.0, 110.0]
  cup/tank:
  - [27.0, 40.0]
  - [42.0, 46.0]
  - [47.0, 59.0]
  - [63.0, 75.0]
  - [77.0, 81.0]
  - [82.0, 97.0]
