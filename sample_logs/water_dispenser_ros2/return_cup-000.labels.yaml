# Hand labels of return_cup-000.mcap: half-open [start, end) in seconds from the log's first message
format: ichain-labels/1
time: relative
edges:
  hand/cup:
  - [10.0, 35.0]
  tank/cup:
  - [0.0, 12.0]
  - [14.0, 15.0]
  - [18.0, 19.0]
  - [21.0, 22.0]
