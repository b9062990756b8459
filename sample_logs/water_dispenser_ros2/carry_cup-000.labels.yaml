# Hand labels of carry_cup-000.mcap: half-open [start, end) in seconds from the log's first message
format: ichain-labels/1
time: relative
edges:
  hand/cup:
  - [8.0, 12.0]
  - [15.0, 19.0]
  - [22.0, 30.0]
