"""Building datasets from bags: every storage format, raw and PNG images, topic maps, mcap."""

from __future__ import annotations

import json
import struct
from pathlib import Path

import numpy as np
import pytest

from plant.bags import BagSource, build_dataset, load_topic_map, read_bag
from plant.errors import BagError
from tests.plant.bags.synthetic import SyntheticRun, rename_topics, synthetic_run, write_bag
from vsdata import Dataset, load_card

FORMATS = ("ros2-mcap", "ros2-sqlite3", "ros1")


def bag_name(fmt: str) -> str:
    return "run.bag" if fmt == "ros1" else "run"


@pytest.fixture(scope="module")
def run() -> SyntheticRun:
    return synthetic_run(load_card("LED"), insertions=3, samples=4, seed=3)


def check_dataset(ds: Dataset, run: SyntheticRun) -> None:
    """The dataset holds exactly the run: crops bit for bit, offsets exactly, labels to 1e-9."""
    assert ds.verify() == []
    assert ds.insertion_ids == sorted(run.ids)
    info = run.info()
    assert ds.info.n_cameras == len(run.cameras)
    for a, b in zip(ds.info.cameras, run.cameras, strict=True):
        assert a.name == b.name
        np.testing.assert_allclose(a.rotation, b.rotation, atol=1e-15)
        np.testing.assert_array_equal(a.position, b.position)
        assert (a.fx, a.fy, a.cx, a.cy, a.width, a.height) == (
            b.fx,
            b.fy,
            b.cx,
            b.cy,
            b.width,
            b.height,
        )
    np.testing.assert_array_equal(ds.info.h, run.h)
    for k, iid in enumerate(run.ids):
        ins = ds.insertion(iid)
        offsets = run.tcps[k] - run.success[k]
        np.testing.assert_array_equal(ins.crops, run.expected_crops(k))
        np.testing.assert_array_equal(ins.offsets, offsets)
        np.testing.assert_array_equal(ins.success_tcp, run.success[k])
        np.testing.assert_allclose(ins.labels, info.labels_from_offsets(offsets), atol=1e-9, rtol=0)
        assert ins.attempts == run.attempts[k]
        assert ins.source["synthetic"] == k and ins.source["kind"] == "bag"


@pytest.mark.parametrize("fmt", FORMATS)
@pytest.mark.parametrize("compressed", [False, True], ids=["raw", "png"])
def test_build_reproduces_the_logged_run(
    run: SyntheticRun, tmp_path: Path, fmt: str, compressed: bool
) -> None:
    bag = write_bag(run, tmp_path / bag_name(fmt), fmt, compressed=compressed)
    summary = build_dataset(bag, tmp_path / "ds", run.card)
    assert summary["insertions"] == 3 and summary["samples"] == 12 and summary["images"] == 24
    ds = Dataset.open(tmp_path / "ds")
    check_dataset(ds, run)
    # the card's val 0.2 and test 0.1 of 3 insertions: one each
    assert {k: len(v) for k, v in ds.splits.items()} == {"train": 1, "val": 1, "test": 1}
    assert sorted(ds.splits["train"] + ds.splits["val"] + ds.splits["test"]) == sorted(run.ids)
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".")] == []


def test_ros1_and_ros2_bags_of_one_run_give_the_same_dataset(
    run: SyntheticRun, tmp_path: Path
) -> None:
    datasets = []
    for fmt in FORMATS:
        bag = write_bag(run, tmp_path / f"{fmt}-{bag_name(fmt)}", fmt)
        build_dataset(bag, tmp_path / f"{fmt}.ds", run.card)
        datasets.append(Dataset.open(tmp_path / f"{fmt}.ds"))
    first = datasets[0]
    for other in datasets[1:]:
        assert other.insertion_ids == first.insertion_ids
        assert other.splits == first.splits
        np.testing.assert_array_equal(other.info.U, first.info.U)
        for iid in first.insertion_ids:
            a, b = first.insertion(iid), other.insertion(iid)
            np.testing.assert_array_equal(a.crops, b.crops)
            np.testing.assert_array_equal(a.offsets, b.offsets)
            np.testing.assert_array_equal(a.labels, b.labels)
            assert a.attempts == b.attempts


def test_success_position_falls_back_to_the_pose_at_the_success(
    run: SyntheticRun, tmp_path: Path
) -> None:
    bag = write_bag(run, tmp_path / "run", "ros2-mcap", success_tcp_in_event=False)
    log = read_bag(bag)
    for k, ins in enumerate(log.successful):
        np.testing.assert_array_equal(ins.success_tcp, run.success[k])


def test_mcap_bags_open_with_the_mcap_library(run: SyntheticRun, tmp_path: Path) -> None:
    from mcap.reader import make_reader

    bag = write_bag(run, tmp_path / "run", "ros2-mcap")
    log = read_bag(bag)
    files = list(bag.glob("*.mcap"))
    assert len(files) == 1
    with files[0].open("rb") as fh:
        reader = make_reader(fh)
        summary = reader.get_summary()
        assert summary is not None
        topics = {c.topic: summary.schemas[c.schema_id].name for c in summary.channels.values()}
        assert topics["/pegvs/cam0/image_raw"] == "sensor_msgs/msg/Image"
        assert topics["/pegvs/cam1/camera_info"] == "sensor_msgs/msg/CameraInfo"
        assert topics["/pegvs/tcp/pose"] == "geometry_msgs/msg/PoseStamped"
        assert topics["/tf_static"] == "tf2_msgs/msg/TFMessage"
        assert all(c.message_encoding == "cdr" for c in summary.channels.values())
        assert all(s.encoding == "ros2msg" and s.data for s in summary.schemas.values())
        events, images = [], 0
        for _schema, channel, message in reader.iter_messages():
            if channel.topic == "/pegvs/events":
                # std_msgs/String in CDR: encapsulation, uint32 length (with NUL), the bytes
                (n,) = struct.unpack_from("<I", message.data, 4)
                events.append(json.loads(message.data[8 : 8 + n - 1].decode()))
            elif channel.topic == "/pegvs/cam0/image_raw":
                images += 1
    assert images == len(run.ids) * len(run.tcps[0])
    successes = [e for e in events if e["event"] == "success"]
    assert [e["insertion"] for e in successes] == [i.insertion_id for i in log.successful]
    assert events[0]["event"] == "session" and events[0]["cameras"] == ["cam0", "cam1"]


def test_a_cell_with_its_own_topic_names_maps_them(run: SyntheticRun, tmp_path: Path) -> None:
    bag = write_bag(run, tmp_path / "ours", "ros2-mcap")
    mapping = {
        "/pegvs/events": "/cell/insertion_events",
        "/pegvs/tcp/pose": "/ur/tcp_pose",
        "/pegvs/cam0/image_raw": "/left/image_rect_color",
        "/pegvs/cam0/camera_info": "/left/camera_info",
        "/pegvs/cam1/image_raw": "/right/image_rect_color",
        "/pegvs/cam1/camera_info": "/right/camera_info",
    }
    theirs = rename_topics(bag, tmp_path / "theirs", mapping)
    with pytest.raises(BagError, match="no topic /pegvs/events"):
        read_bag(theirs)
    toml = tmp_path / "cell.toml"
    toml.write_text(
        """
[topics]
events = "/cell/insertion_events"
tcp_pose = "/ur/tcp_pose"

[cameras.cam0]
image = "/left/image_rect_color"
camera_info = "/left/camera_info"

[cameras.cam1]
image = "/right/image_rect_color"
camera_info = "/right/camera_info"

[pairing]
tolerance = "2 ms"
"""
    )
    build_dataset(theirs, tmp_path / "ds", run.card, topics=toml)
    check_dataset(Dataset.open(tmp_path / "ds"), run)


def test_topic_map_problems_name_the_key(tmp_path: Path) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text('[topics]\nevent = "/x"\n')
    with pytest.raises(BagError, match=r"unknown key\(s\) event"):
        load_topic_map(bad)
    bad.write_text("[pairing]\ntolerance = 5\n")
    with pytest.raises(BagError, match=r"pairing\.tolerance"):
        load_topic_map(bad)
    bad.write_text("[topics\n")
    with pytest.raises(BagError, match="not valid TOML"):
        load_topic_map(bad)
    with pytest.raises(BagError, match="no such file"):
        load_topic_map(tmp_path / "absent.toml")
    good = tmp_path / "good.toml"
    good.write_text('[cell]\nhole = ["1 mm", "0 mm", "1.6 mm"]\nl = [0, 0, -1]\n')
    tmap = load_topic_map(good)
    assert tmap.hole_value == pytest.approx((1e-3, 0.0, 1.6e-3))
    assert tmap.l_value == (0.0, 0.0, -1.0)


def test_bag_source_plugs_into_vsdata_build(run: SyntheticRun, tmp_path: Path) -> None:
    import argparse

    from vsdata.sources import load_source

    source = load_source("bag")
    assert isinstance(source, BagSource)
    parser = argparse.ArgumentParser()
    source.add_arguments(parser)
    bag = write_bag(run, tmp_path / "run.bag", "ros1")
    args = parser.parse_args(["--bag", str(bag), "--card", "LED"])
    summary = source.build(args, tmp_path / "ds", progress=False)
    assert summary["storage"] == "ros1" and summary["insertions"] == 3
    check_dataset(Dataset.open(tmp_path / "ds"), run)


def test_camera_extrinsics_compose_along_a_tf_chain(run: SyntheticRun, tmp_path: Path) -> None:
    bag = write_bag(run, tmp_path / "run", "ros2-mcap", tf_chain=True)
    log = read_bag(bag)
    for got, want in zip(log.cameras, run.cameras, strict=True):
        np.testing.assert_allclose(got.rotation, want.rotation, atol=1e-12)
        np.testing.assert_allclose(got.position, want.position, atol=1e-12)
    build_dataset(bag, tmp_path / "ds", run.card)
    ds = Dataset.open(tmp_path / "ds")
    for k, iid in enumerate(run.ids):
        crops = ds.insertion(iid).crops
        # float rounding of the composed transforms may move a crop by far less than a level
        assert np.abs(crops.astype(int) - run.expected_crops(k).astype(int)).max() <= 1


def test_ros1_headers_number_their_messages(run: SyntheticRun, tmp_path: Path) -> None:
    from rosbags.highlevel import AnyReader

    bag = write_bag(run, tmp_path / "run.bag", "ros1")
    with AnyReader([bag]) as reader:
        conns = [c for c in reader.connections if c.topic == "/pegvs/cam0/image_raw"]
        seqs = [
            reader.deserialize(raw, c.msgtype).header.seq for c, _t, raw in reader.messages(conns)
        ]
    assert seqs == list(range(len(seqs))) and len(seqs) == 12


@pytest.mark.parametrize("encoding", ["rgb8", "bgr8", "rgba8", "bgra8", "mono8", "png", "jpeg"])
def test_image_encodings_a_cell_may_log(encoding: str) -> None:
    import cv2

    from plant.bags._messages import COMPRESSED_IMAGE, IMAGE, Codec, decode_image

    rng = np.random.default_rng(0)
    rgb = rng.integers(0, 256, (6, 5, 3), dtype=np.uint8)
    codec = Codec(ros1=False)
    if encoding in ("png", "jpeg"):
        ok, buf = cv2.imencode("." + encoding, cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
        assert ok
        msg = codec._types[COMPRESSED_IMAGE](
            header=codec.image(0, "f", rgb).header, format=encoding, data=buf.reshape(-1)
        )
        out = decode_image(msg, COMPRESSED_IMAGE, "here")
        assert out.shape == rgb.shape
        if encoding == "png":
            np.testing.assert_array_equal(out, rgb)
        return
    conv = {
        "rgb8": None,
        "bgr8": cv2.COLOR_RGB2BGR,
        "rgba8": cv2.COLOR_RGB2RGBA,
        "bgra8": cv2.COLOR_RGB2BGRA,
        "mono8": cv2.COLOR_RGB2GRAY,
    }[encoding]
    pixels = rgb if conv is None else cv2.cvtColor(rgb, conv)
    channels = 1 if pixels.ndim == 2 else pixels.shape[2]
    msg = codec.image(0, "f", rgb)
    msg.encoding, msg.step, msg.data = encoding, 5 * channels, pixels.reshape(-1)
    out = decode_image(msg, IMAGE, "here")
    want = cv2.cvtColor(pixels, cv2.COLOR_GRAY2RGB) if encoding == "mono8" else rgb
    np.testing.assert_array_equal(out, want)
    msg.data = pixels.reshape(-1)[:-3]
    with pytest.raises(BagError, match="truncated or malformed"):
        decode_image(msg, IMAGE, "here")
