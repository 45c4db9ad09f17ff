"""The bag writer's bytes against golden bags in tests/data, and what third-party readers
(rosbags, mcap's indexed and stream readers, mcap_ros2) read from them.

The golden bags are the writer's reference output, byte for byte: ``.mcap`` files (header,
chunks, message indexes, metadata records, summary, footer) and ``metadata.yaml``, for each
chunk compression and a split. The messages are fixed here (their own labels and topics,
serialized by rosbags' CDR, so nothing outside the writer moves them); zstd and lz4 bytes
also depend on the compressor's version (zstandard 0.26.0 and lz4 4.4.5 made them). A change
of the bytes on purpose writes them anew: ``python tests/test_bag_golden.py``.
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np
import pytest
from bag_readers import data_field, every_reader

from clutch_bag.bag import BagInfo, BagWriter, qos_dict, read_bag, typestore

DATA = Path(__file__).parent / "data"
LABELS = ("seq", "time", "engine_speed", "clutch_speed", "slip_speed", "clutch_torque",
          "locked")
STATE, SPEED, LOG, NEVER = "/golden/state", "/golden/engine_speed", "/golden/log", "/golden/never"
TYPES = {STATE: "std_msgs/msg/Float64MultiArray", SPEED: "std_msgs/msg/Float64",
         LOG: "std_msgs/msg/String", NEVER: "std_msgs/msg/Bool"}
# (folder, compression, samples at 1 kHz, chunk size in bytes, split size in bytes)
GOLDEN = (("golden_zstd", "zstd", 300, 8192, 12_000), ("golden_lz4", "lz4", 60, 4096, 0),
          ("golden_none", "none", 40, 4096, 0))


def state_values(k: int) -> tuple[float, ...]:
    """The doubles of state sample ``k`` (a slipping clutch that locks at sample 200)."""
    t = k * 1e-3
    slip = max(0.0, 100.0 * (1.0 - k / 200.0)) + 0.05 * math.sin(2 * math.pi * 7.3 * t)
    return (float(k), t, 100.0 + 0.1 * math.sin(t), 100.0 - slip, slip, 20.0 + math.cos(t),
            float(k >= 200))


def golden_messages(samples: int) -> list[tuple[str, int, int, bytes]]:
    """(topic, log time ns, publish time ns, CDR bytes) in writing order: the state every
    sample, the engine speed every 10th, a log line every 50th; nothing on NEVER."""
    store = typestore()
    types = store.types
    layout = types["std_msgs/msg/MultiArrayLayout"](
        dim=[types["std_msgs/msg/MultiArrayDimension"](label=",".join(LABELS),
                                                       size=len(LABELS), stride=len(LABELS))],
        data_offset=0)
    out = []
    for k in range(samples):
        log_ns = 1_700_000_000_000_000_000 + k * 1_000_000
        values = state_values(k)
        state = types[TYPES[STATE]](layout=layout, data=np.asarray(values, float))
        out.append((STATE, log_ns, log_ns - 250_000,
                    bytes(store.serialize_cdr(state, TYPES[STATE]))))
        if k % 10 == 0:
            speed = types[TYPES[SPEED]](data=values[2])
            out.append((SPEED, log_ns, log_ns, bytes(store.serialize_cdr(speed, TYPES[SPEED]))))
        if k % 50 == 0:
            line = types[TYPES[LOG]](data=f"sample {k}: slip {values[4]:.3f} rad/s")
            out.append((LOG, log_ns + 1, log_ns, bytes(store.serialize_cdr(line, TYPES[LOG]))))
    return out


def write_golden(path: Path, compression: str, samples: int, chunk_size: int,
                 split_size: int) -> None:
    """One golden bag: every topic declared first (NEVER gets no message), a parameters
    record and another metadata record, the final record given to ``close``."""
    writer = BagWriter(path, compression=compression, chunk_size=chunk_size,
                       split_size=split_size, ros_distro="kilted",
                       custom_data={"recorded_at": "2023-11-14T22:13:20+0000", "rig": "golden"})
    writer.add_topic(STATE, TYPES[STATE], [qos_dict(depth=1000)])
    writer.add_topic(SPEED, TYPES[SPEED], [qos_dict(depth=1000)])
    writer.add_topic(LOG, TYPES[LOG], [qos_dict(depth=100, reliability="best_effort",
                                                durability="transient_local")])
    writer.add_topic(NEVER, TYPES[NEVER], [qos_dict(depth=7)])
    writer.add_parameters("/clutch_controller", {"slip_pid.p": 9.0, "law": "golden",
                                                 "gains": [1.0, 2.5]})
    writer.add_metadata("golden/notes", {"purpose": "writer bytes", "samples": str(samples)})
    for topic, log_ns, publish_ns, data in golden_messages(samples):
        writer.write(topic, log_ns, data, publish_ns)
    writer.close(metadata={"golden/final": {"messages": str(writer.message_count)}})


def _bag_bytes(bag: Path) -> dict[str, bytes]:
    return {f.name: f.read_bytes() for f in sorted(bag.iterdir())}


@pytest.mark.parametrize("name, compression, samples, chunk_size, split_size", GOLDEN,
                         ids=[g[0] for g in GOLDEN])
def test_the_writer_writes_the_golden_bytes(tmp_path, name, compression, samples, chunk_size,
                                            split_size):
    write_golden(tmp_path / name, compression, samples, chunk_size, split_size)
    golden, written = _bag_bytes(DATA / name), _bag_bytes(tmp_path / name)
    assert sorted(written) == sorted(golden)
    assert any(f.endswith(".mcap") for f in golden) and "metadata.yaml" in golden
    for file, data in golden.items():
        assert written[file] == data, file
    text = golden["metadata.yaml"].decode()
    info = BagInfo.parse(text)      # the typed metadata: its parser reads what it writes
    assert info.to_yaml() == text and info.topics is not None
    assert info.relative_file_paths == sorted(f for f in golden if f.endswith(".mcap"))


@pytest.mark.parametrize("name, compression, samples, chunk_size, split_size", GOLDEN,
                         ids=[g[0] for g in GOLDEN])
def test_third_party_readers_read_the_golden_bags(name, compression, samples, chunk_size,
                                                  split_size):
    bag = DATA / name
    expected = golden_messages(samples)
    got = every_reader(bag)
    raw = sorted(((topic, log_ns, data) for topic, log_ns, _, data in expected),
                 key=lambda m: (m[0], m[1]))
    for reader in ("ours", "rosbags", "mcap", "mcap_stream"):
        assert got[reader] == raw, reader
    store = typestore()
    decoded = sorted(((topic, log_ns, data_field(store.deserialize_cdr(data, TYPES[topic])))
                      for topic, log_ns, data in raw), key=lambda m: (m[0], m[1]))
    assert got["mcap_ros2"] == decoded
    states = [m for m in decoded if m[0] == STATE]
    assert [m[2] for m in states] == [state_values(k) for k in range(samples)]
    ours = read_bag(bag, topics=())
    assert not ours.problems and not ours.truncated
    assert ours.counts == {STATE: samples, SPEED: (samples + 9) // 10, LOG: (samples + 49) // 50}
    assert ours.metadata_counts == {**ours.counts, NEVER: 0}
    assert ours.parameters() == {"clutch_controller": {"slip_pid.p": 9.0, "law": "golden",
                                                       "gains": [1.0, 2.5]}}
    assert ours.metadata["golden/final"] == {"messages": str(len(expected))}
    files = sorted(bag.glob("*.mcap"))
    assert len(files) == (2 if split_size else 1)
    from mcap.reader import make_reader

    for file in files:
        with open(file, "rb") as stream:
            summary = make_reader(stream).get_summary()
        assert {c.compression for c in summary.chunk_indexes} == \
            {"" if compression == "none" else compression}


if __name__ == "__main__":  # write the golden bags anew: python tests/test_bag_golden.py
    import shutil

    for name, *options in GOLDEN:
        shutil.rmtree(DATA / name, ignore_errors=True)
        write_golden(DATA / name, *options)
        print(name, sum(f.stat().st_size for f in (DATA / name).iterdir()), "bytes",
              file=sys.stderr)
