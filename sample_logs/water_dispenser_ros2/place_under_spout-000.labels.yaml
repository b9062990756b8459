# Hand labels of place_under_spout-000.mcap: half-open [start, end) in seconds from the log's first message
format: ichain-labels/1
time: relative
edges:
  hand/cup:
  - [11.0, 31.0]
  tank/cup:
  - [25.0, 26.0]
  - [27.0, 28.0]
  - [30.0, 38.0]
