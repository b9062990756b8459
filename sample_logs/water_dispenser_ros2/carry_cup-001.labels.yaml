# Hand labels of carry_cup-001.mcap: half-open [start, end) in seconds from the log's first message
format: ichain-labels/1
time: relative
edges:
  hand/cup:
  - [14.0, 18.0]
  - [21.0, 25.0]
  - [28.0, 37.0]
