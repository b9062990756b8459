# Hand labels of place_under_spout-001.mcap: half-open [start, end) in seconds from the log's first message
format: ichain-labels/1
time: relative
edges:
  hand/cup:
  - [15.0, 46.0]
  tank/cup:
  - [30.0, 31.0]
  - [34.0, 35.0]
  - [37.0, 39.0]
  - [41.0, 42.0]
  - [45.0, 53.0]
