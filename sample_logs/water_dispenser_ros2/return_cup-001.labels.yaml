# Hand labels of return_cup-001.mcap: half-open [start, end) in seconds from the log's first message
format: ichain-labels/1
time: relative
edges:
  hand/cup:
  - [16.0, 23.0]
  - [26.0, 42.0]
  tank/cup:
  - [0.0, 18.0]
  - [20.0, 21.0]
  - [22.0, 28.0]
