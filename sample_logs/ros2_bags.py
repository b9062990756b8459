"""Convert ichain-log/1 water_dispenser logs into ROS 2 bags (MCAP, CDR) written by mcap_ros2, not ichain.

    python sample_logs/ros2_bags.py sample_logs/water_dispenser sample_logs/water_dispenser_ros2 --seed 1

Each native log (1 Hz control grid) becomes one bag with the topics a real robot cell would record
(no /ichain/... topics, no ichain metadata), plus a sidecar `<stem>.labels.yaml` with the hand labels:

| topic | type | rate | content |
|---|---|---|---|
| /hand/pose | geometry_msgs/msg/PoseStamped | 50 Hz | hand x, y, z; roll quaternion of hand.theta |
| /hand/joint_states | sensor_msgs/msg/JointState | 100 Hz | [wrist_joint, finger_joint]: [theta, 0.04 closed / 0.0 open] |
| /camera/cup_pose | geometry_msgs/msg/PoseStamped | 30 Hz | cup x, y, z; roll quaternion of cup.theta; logged 40 ms after its header stamp |
| /cup/fill | std_msgs/msg/Float64MultiArray | 10 Hz | [cup.water, cup.temp] |
| /tank/state | std_msgs/msg/Float64MultiArray | 10 Hz | [tank.water, tank.temp] |
| /buttons/joint_states | sensor_msgs/msg/JointState | 20 Hz | [dispense_button, power_button]: depression * 0.001 m |
| /hand/target | geometry_msgs/msg/PoseStamped | 10 Hz | the command x, y, z; roll quaternion of command.theta |
| /gripper/command | std_msgs/msg/Float64MultiArray | 10 Hz | [1.0 if command.closed else 0.0] |

cup.dwater and tank.dwater are not published: a mapping derives them as a difference on the grid.

Timing. The 1 Hz world is discrete: during [t_k, t_{k+1}) every topic publishes row k's values (held)
at its own rate. Message i of period k is nominally at t_k + i/rate; the first one (i = 0) lands
exactly on t_k, the others carry a uniform +-2 ms jitter, so no message ever leaves the period whose
values it carries (a last-value-at-or-before resampler on the grid, or one sampling anywhere inside
a period, gets row k back exactly). The camera's header.stamp is that true time; its MCAP log_time is
40 ms later, so only a mapping that reads header stamps lines it up. The bag starts at the native
log's first grid time and ends one period after its last row.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import math
from collections.abc import Callable, Iterable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import mcap.writer
import yaml
import zstandard
from mcap.writer import CompressionType, IndexType
from mcap.writer import Writer as McapWriter
from mcap_ros2.writer import Writer, _library_identifier

SEC = 1_000_000_000
JITTER_NS = 2_000_000
CAMERA_LATENCY_NS = 40_000_000
FINGER_CLOSED = 0.04      # finger_joint position (m) when the hand is closed
BUTTON_METRES = 0.001     # one depression unit, in metres
LABELS_FORMAT = "ichain-labels/1"
ZSTD_LEVEL = 19           # about a quarter smaller than mcap's default level 3 at these rates

# -- message definitions (ros2msg, concatenated as rosbag2 stores them; comments trimmed) -------------

_SEP = "=" * 80
_TIME = "int32 sec\nuint32 nanosec\n"
_HEADER = "builtin_interfaces/Time stamp\nstring frame_id\n"
_POSE_STAMPED = "\n".join([
    "# A Pose with reference coordinate frame and timestamp\n\nstd_msgs/Header header\nPose pose\n",
    _SEP, "MSG: geometry_msgs/Pose",
    "# A representation of pose in free space, composed of position and orientation.\n\n"
    "Point position\nQuaternion orientation\n",
    _SEP, "MSG: geometry_msgs/Point", "# This contains the position of a point in free space\n"
    "float64 x\nfloat64 y\nfloat64 z\n",
    _SEP, "MSG: geometry_msgs/Quaternion",
    "# This represents an orientation in free space in quaternion form.\n\n"
    "float64 x 0\nfloat64 y 0\nfloat64 z 0\nfloat64 w 1\n",
    _SEP, "MSG: std_msgs/Header", _HEADER,
    _SEP, "MSG: builtin_interfaces/Time", _TIME,
])
_JOINT_STATE = "\n".join([
    "std_msgs/Header header\n\nstring[] name\nfloat64[] position\nfloat64[] velocity\nfloat64[] effort\n",
    _SEP, "MSG: std_msgs/Header", _HEADER,
    _SEP, "MSG: builtin_interfaces/Time", _TIME,
])
_FLOAT64_MULTI_ARRAY = "\n".join([
    "# Please look at the MultiArrayLayout message definition for\n# documentation on all multiarrays.\n\n"
    "MultiArrayLayout  layout        # specification of data layout\n"
    "float64[]         data          # array of data\n",
    _SEP, "MSG: std_msgs/MultiArrayLayout",
    "MultiArrayDimension[] dim # Array of dimension properties\n"
    "uint32 data_offset        # padding elements at front of data\n",
    _SEP, "MSG: std_msgs/MultiArrayDimension",
    "string label   # label of given dimension\n"
    "uint32 size    # size of given dimension (in type units)\n"
    "uint32 stride  # stride of given dimension\n",
])
MSGDEFS = {
    "geometry_msgs/msg/PoseStamped": _POSE_STAMPED,
    "sensor_msgs/msg/JointState": _JOINT_STATE,
    "std_msgs/msg/Float64MultiArray": _FLOAT64_MULTI_ARRAY,
}


# -- message builders --------------------------------------------------------------------------

def roll_quaternion(theta: float) -> dict[str, float]:
    """The unit quaternion of a rotation by `theta` about the x axis (roll)."""
    return {"x": math.sin(theta / 2), "y": 0.0, "z": 0.0, "w": math.cos(theta / 2)}


def _stamp(ns: int) -> dict[str, int]:
    return {"sec": ns // SEC, "nanosec": ns % SEC}


def _pose(frame_id: str, x: float, y: float, z: float, theta: float) -> Callable[[int], dict[str, Any]]:
    pose = {"position": {"x": float(x), "y": float(y), "z": float(z)}, "orientation": roll_quaternion(float(theta))}
    return lambda ns: {"header": {"stamp": _stamp(ns), "frame_id": frame_id}, "pose": pose}


def _joints(names: list[str], position: list[float]) -> Callable[[int], dict[str, Any]]:
    return lambda ns: {"header": {"stamp": _stamp(ns), "frame_id": ""}, "name": names,
                       "position": position, "velocity": [], "effort": []}


def _array(label: str, data: list[float]) -> Callable[[int], dict[str, Any]]:
    msg = {"layout": {"dim": [{"label": label, "size": len(data), "stride": len(data)}], "data_offset": 0},
           "data": [float(v) for v in data]}
    return lambda ns: msg


# topic -> (type, rate_hz, log latency ns, columns it needs, builder of row -> (stamp -> message))
Builder = Callable[[pd.Series], Callable[[int], dict[str, Any]]]
TOPICS: dict[str, tuple[str, float, int, tuple[str, ...], Builder]] = {
    "/hand/pose": ("geometry_msgs/msg/PoseStamped", 50, 0, ("hand.x", "hand.y", "hand.z", "hand.theta"),
                   lambda r: _pose("base_link", r["hand.x"], r["hand.y"], r["hand.z"], r["hand.theta"])),
    "/hand/joint_states": ("sensor_msgs/msg/JointState", 100, 0, ("hand.theta", "hand.closed"),
                           lambda r: _joints(["wrist_joint", "finger_joint"],
                                             [float(r["hand.theta"]), FINGER_CLOSED if r["hand.closed"] else 0.0])),
    "/camera/cup_pose": ("geometry_msgs/msg/PoseStamped", 30, CAMERA_LATENCY_NS,
                         ("cup.x", "cup.y", "cup.z", "cup.theta"),
                         lambda r: _pose("camera_color_optical_frame", r["cup.x"], r["cup.y"], r["cup.z"],
                                         r["cup.theta"])),
    "/cup/fill": ("std_msgs/msg/Float64MultiArray", 10, 0, ("cup.water", "cup.temp"),
                  lambda r: _array("water_temp", [r["cup.water"], r["cup.temp"]])),
    "/tank/state": ("std_msgs/msg/Float64MultiArray", 10, 0, ("tank.water", "tank.temp"),
                    lambda r: _array("water_temp", [r["tank.water"], r["tank.temp"]])),
    "/buttons/joint_states": ("sensor_msgs/msg/JointState", 20, 0,
                              ("dispense_button.depression", "power_button.depression"),
                              lambda r: _joints(["dispense_button", "power_button"],
                                                [int(r["dispense_button.depression"]) * BUTTON_METRES,
                                                 int(r["power_button.depression"]) * BUTTON_METRES])),
    "/hand/target": ("geometry_msgs/msg/PoseStamped", 10, 0, ("command.x", "command.y", "command.z", "command.theta"),
                     lambda r: _pose("base_link", r["command.x"], r["command.y"], r["command.z"],
                                     r["command.theta"])),
    "/gripper/command": ("std_msgs/msg/Float64MultiArray", 10, 0, ("command.closed",),
                         lambda r: _array("closed", [1.0 if r["command.closed"] else 0.0])),
}


def message_times(t0: int, period_ns: int, rate_hz: float, rng: np.random.Generator,
                  jitter_ns: int = JITTER_NS) -> np.ndarray:
    """Stamps of one period's messages: t0 + i/rate, i = 0 exactly on t0, the rest jittered, all < t0 + period."""
    n = math.ceil(rate_hz * period_ns / SEC)
    nominal = np.array([t0 + round(i * SEC / rate_hz) for i in range(n)], dtype=np.int64)
    nominal = nominal[nominal < t0 + period_ns]
    # whole microseconds, as a typical driver clock gives them (and they compress better)
    jitter = rng.integers(-(jitter_ns // 1000), jitter_ns // 1000 + 1, size=len(nominal)) * 1000
    jitter[0] = 0
    return np.clip(nominal + jitter, t0, t0 + period_ns - 1)


def label_runs(times_ns: np.ndarray, active: Iterable[bool], period_ns: int) -> list[tuple[int, int]]:
    """Half-open [start, end) runs of True rows, in ns: end is the first False row after, or last row + 1 period."""
    runs, start = [], None
    for t, on in zip(times_ns, active):
        if on and start is None:
            start = int(t)
        elif not on and start is not None:
            runs.append((start, int(t)))
            start = None
    if start is not None:
        runs.append((start, int(times_ns[-1]) + period_ns))
    return runs


def labels_document(frame: pd.DataFrame, edges: Iterable[str], origin_ns: int, period_ns: int) -> dict[str, Any]:
    times = frame.index.to_numpy(dtype=np.int64)
    out: dict[str, list[list[float]]] = {}
    for edge in edges:
        if edge in frame.columns and frame[edge].any():
            out[edge] = [[round((a - origin_ns) / SEC, 9), round((b - origin_ns) / SEC, 9)]
                         for a, b in label_runs(times, frame[edge].to_numpy(dtype=bool), period_ns)]
    return {"format": LABELS_FORMAT, "time": "relative", "edges": out}


def labels_path(bag: Path) -> Path:
    return bag.with_name(bag.stem + ".labels.yaml")


def _rosbag2_metadata(counts: dict[str, int], first_ns: int, last_ns: int, file_name: str) -> str:
    topics = [{"topic_metadata": {"name": topic, "type": TOPICS[topic][0], "serialization_format": "cdr",
                                  "offered_qos_profiles": "", "type_description_hash": ""},
               "message_count": n} for topic, n in counts.items()]
    info = {"version": 9, "storage_identifier": "mcap", "duration": {"nanoseconds": last_ns - first_ns},
            "starting_time": {"nanoseconds_since_epoch": first_ns}, "message_count": sum(counts.values()),
            "topics_with_message_count": topics, "compression_format": "", "compression_mode": "",
            "relative_file_paths": [file_name], "custom_data": None, "ros_distro": "jazzy"}
    return yaml.safe_dump({"rosbag2_bagfile_information": info}, sort_keys=False)


class _Zstd:
    def __init__(self, level: int) -> None:
        self._c = zstandard.ZstdCompressor(level=level)

    def compress(self, data: bytes) -> bytes:
        return self._c.compress(data)


@contextlib.contextmanager
def _zstd_level(level: int) -> Iterator[None]:
    """mcap's Writer compresses chunks with `zstandard.compress` (level 3) and has no level option:
    swap in a compressor of the given level while one file is written (the files stay plain zstd)."""
    saved = mcap.writer.zstandard
    mcap.writer.zstandard = _Zstd(level)
    try:
        yield
    finally:
        mcap.writer.zstandard = saved


def _writer(f: Any, chunk_size: int) -> Writer:
    """mcap_ros2's Writer, minus the per-message index.

    At these rates (about 240 messages a second) the uncompressed message indexes (16 bytes a
    message) would be most of the file; readers fall back to scanning chunks without them. The
    Writer does not expose `index_types`, so its inner mcap writer is swapped before anything is
    written to `f`.
    """
    w = Writer(io.BytesIO(), chunk_size=chunk_size, compression=CompressionType.ZSTD)
    w._writer = McapWriter(f, chunk_size=chunk_size, compression=CompressionType.ZSTD,
                           index_types=IndexType.ALL & ~IndexType.MESSAGE)
    w._writer.start(profile="ros2", library=_library_identifier())
    return w


def write_ros2_bag(frame: pd.DataFrame, out_path: str | Path, rng: np.random.Generator, *,
                   period_ns: int = SEC, edges: Iterable[str] = (), jitter_ns: int = JITTER_NS,
                   camera_latency_ns: int = CAMERA_LATENCY_NS, topics: Iterable[str] | None = None,
                   chunk_size: int = 4 * 1024 * 1024) -> Path:
    """Write one ROS 2 bag from a frame on the control grid (index: grid time in ns, columns `obj.var`).

    Topics whose columns the frame lacks are left out. Writes `<stem>.labels.yaml` beside the bag for
    every edge in `edges` with a True row. Returns the bag's path.
    """
    out_path = Path(out_path)
    out_path.parent.mkdir(parents=True, exist_ok=True)
    times = frame.index.to_numpy(dtype=np.int64)
    if len(times) == 0:
        raise ValueError("empty frame")
    wanted = [t for t in (topics or TOPICS) if all(c in frame.columns for c in TOPICS[t][3])]
    rows = [r for _, r in frame.iterrows()]
    # (log_time, topic index, stamp, message factory) for every message, then written in log-time order
    plan: list[tuple[int, int, int, Callable[[int], dict[str, Any]]]] = []
    for ti, topic in enumerate(wanted):
        _, rate, latency, _, build = TOPICS[topic]
        latency = camera_latency_ns if latency else 0
        for k, t in enumerate(times):
            make = build(rows[k])
            for stamp in message_times(int(t), period_ns, rate, rng, jitter_ns):
                plan.append((int(stamp) + latency, ti, int(stamp), make))
    plan.sort(key=lambda m: (m[0], m[1]))
    counts = {t: 0 for t in wanted}
    tmp = out_path.with_name(f".{out_path.name}.tmp")
    with open(tmp, "wb") as f, _zstd_level(ZSTD_LEVEL):
        w = _writer(f, chunk_size)
        schemas = {name: w.register_msgdef(name, MSGDEFS[name]) for name in dict.fromkeys(TOPICS[t][0] for t in wanted)}
        for log_time, ti, stamp, make in plan:
            topic = wanted[ti]
            w.write_message(topic, schemas[TOPICS[topic][0]], make(stamp), log_time=log_time,
                            publish_time=log_time, sequence=0)
            counts[topic] += 1
        w.add_metadata("rosbag2", {"serialized_metadata": _rosbag2_metadata(counts, plan[0][0], plan[-1][0],
                                                                            out_path.name)})
        w.finish()
    tmp.replace(out_path)
    origin = plan[0][0]   # the earliest log_time in the file: the labels' time origin
    doc = labels_document(frame, edges, origin, period_ns)
    labels_path(out_path).write_text(
        "# Hand labels of " + out_path.name + ": half-open [start, end) in seconds from the log's first message\n"
        + yaml.safe_dump(doc, sort_keys=False, default_flow_style=None))
    return out_path


def convert_log(src: str | Path, out: str | Path, seed: int = 0) -> Path:
    """Convert one native water_dispenser log to a bag. `out` is a folder (the bag keeps the stem) or a .mcap path."""
    from ichain_cli.logs.reader import read_episode
    from ichain_cli.spec import load_pipeline

    src, out = Path(src), Path(out)
    episode = read_episode(src, load_pipeline("water_dispenser"))
    bag = out if out.suffix == ".mcap" else out / src.name
    # one stream per file, derived from the seed and the file name, so files do not depend on each other
    rng = np.random.default_rng([seed, *src.stem.encode()])
    return write_ros2_bag(episode.frame, bag, rng, period_ns=episode.period_ns, edges=episode.edges)


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    ap.add_argument("src", type=Path, help="folder of ichain-log/1 water_dispenser logs")
    ap.add_argument("out", type=Path, help="folder for the bags and their .labels.yaml")
    ap.add_argument("--seed", type=int, default=1)
    args = ap.parse_args(argv)
    total = 0
    for src in sorted(args.src.glob("*.mcap")):
        bag = convert_log(src, args.out, args.seed)
        size = bag.stat().st_size + labels_path(bag).stat().st_size
        total += size
        print(f"{bag}  {size / 1024:.0f} KiB")
    print(f"total {total / 1024:.0f} KiB")


if __name__ == "__main__":
    main()
