"""The MCAP message index: the same messages as the mcap package finds, without decompressing."""

from __future__ import annotations

from mcap.reader import make_reader
from mcap_dialects import UNINDEXED, write_json, write_ros1

from pilotnet.logs.index import McapIndex, normalize_schema_name


def test_message_index_parsing_agrees_with_the_mcap_reader(tmp_path):
    """The frame index built from message indexes lists the same (time, topic) messages as
    mcap's own iter_messages over the file."""
    p = tmp_path / "ros1.mcap"
    write_ros1(p, n=30)
    with open(p, "rb") as f:
        ref = {}
        for _s, ch, m in make_reader(f).iter_messages():
            ref.setdefault(ch.topic, []).append(m.log_time)
    log = McapIndex(p)
    assert log.indexed
    assert {t: list(i.times_ns) for t, i in log.topics.items()} == ref
    log.close()


def test_schema_name_spellings_normalize():
    """ROS 2 with and without /msg/, IDL '::' and protobuf dots all name the same type."""
    names = [
        "sensor_msgs/msg/Image",
        "sensor_msgs/Image",
        "sensor_msgs::msg::Image",
        "sensor_msgs.msg.Image",
    ]
    assert {normalize_schema_name(n) for n in names} == {"sensor_msgs/Image"}
    assert normalize_schema_name("foxglove.CompressedImage") == "foxglove/CompressedImage"


def test_index_and_scan_agree_message_for_message(tmp_path):
    """An indexed file and the same messages unindexed give equal times per topic, and every
    message reads back with the payload mcap's reader sees."""
    a, b = tmp_path / "a.mcap", tmp_path / "b.mcap"
    write_json(a, n=7, chunk_size=1500)
    write_json(b, n=7, **UNINDEXED)
    ia, ib = McapIndex(a), McapIndex(b)
    assert ia.indexed and not ib.indexed and not ib.truncated
    assert {t: list(x.times_ns) for t, x in ia.topics.items()} == {
        t: list(x.times_ns) for t, x in ib.topics.items()
    }
    with open(a, "rb") as f:
        ref = [(c.topic, m.data) for _s, c, m in make_reader(f).iter_messages()]
    got = []
    for topic, idx in ia.topics.items():
        got += [(topic, ia.raw_message(idx, j)[2]) for j in range(len(idx))]
    assert sorted(got) == sorted(ref)
    ia.close()
    ib.close()
