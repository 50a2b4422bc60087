"""The benchmark helpers run (tiny sizes) and report consistent figures."""

from pneumatic_cascade.bag import cdr, open_bag
from pneumatic_cascade.bench.bag import SYNTH_TOPICS, bench_read, main, synthesize_contract_bag
from pneumatic_cascade.core import topics


def test_synthesize_contract_bag(tmp_path):
    info = synthesize_contract_bag(tmp_path / "s", duration_s=0.2, bag_dir=True, compression="zstd")
    assert info["messages"] == 5 * 200
    bag = open_bag(tmp_path / "s")
    assert bag.message_counts == {t.name: 200 for t in SYNTH_TOPICS}
    js = [m for _t, _lt, _pt, m in bag.iter_messages(topics.JOINT_STATES.name, decode=True)]
    assert js[1].stamp - js[0].stamp == 1_000_000 and js[0].name == (topics.AXIS_JOINT,)
    ref = [m for _t, _lt, _pt, m in bag.iter_messages(topics.REFERENCE.name, decode=True)]
    assert len(ref[5].points[0].effort) == 1  # jerk convention
    assert info["write_us_per_msg"] > 0


def test_bench_read(tmp_path):
    path = tmp_path / "s.mcap"
    synthesize_contract_bag(path, duration_s=0.1)
    r = bench_read(path)
    assert r["messages"] == r["mcap_ros2_messages"] == 500
    for key in (
        "ours_raw_msgs_per_s",
        "ours_decoded_msgs_per_s",
        "ours_batched_decoded_msgs_per_s",
        "mcap_ros2_msgs_per_s",
        "decode_joint_state_msgs_per_s",
        "decode_fluid_pressure_msgs_per_s",
    ):
        assert r[key] > 0
    assert r["report"].startswith("500 messages")


def test_main(tmp_path, capsys):
    assert main(["--duration", "0.05", "--no-mcap-ros2"]) == 0
    assert '"ours_decoded_msgs_per_s"' in capsys.readouterr().out


def test_baselines_do_the_same_work(tmp_path):
    """mcap and rosbags read the same messages as ours; the joint_states numpy columns are those of
    the decoder; rosbags is skipped (with a reason) on a bare .mcap file."""
    import numpy as np

    from pneumatic_cascade.bench.bag import bench_baselines, joint_state_columns

    synthesize_contract_bag(tmp_path / "d", duration_s=0.1, bag_dir=True)
    r = bench_baselines(tmp_path / "d", repeat=1)
    for lib in ("ours", "mcap", "rosbags"):
        assert r[lib + "_raw_messages"] == 500 and r[lib + "_joint_states_numpy_messages"] == 100
    assert {
        "ratio_raw_vs_mcap",
        "ratio_raw_vs_rosbags",
        "ratio_joint_states_numpy_vs_mcap",
        "ratio_joint_states_numpy_vs_rosbags",
    } <= set(r)
    bag = open_bag(tmp_path / "d")
    raw = [d for _t, _lt, _pt, d in bag.iter_messages(topics.JOINT_STATES.name)]
    dec = [m for _t, _lt, _pt, m in bag.iter_messages(topics.JOINT_STATES.name, decode=True)]
    other = cdr.encode(cdr.JointState(7, ("axis",), (1.0,), (), (), "frame"))  # another shape
    cols = joint_state_columns(raw + [other])
    np.testing.assert_array_equal(cols["stamp_ns"], [m.stamp for m in dec] + [7])
    np.testing.assert_array_equal(cols["velocity"], [m.velocity[0] for m in dec] + [np.nan])

    synthesize_contract_bag(tmp_path / "f.mcap", duration_s=0.05)
    r = bench_baselines(tmp_path / "f.mcap", repeat=1)
    assert r["rosbags_raw_msgs_per_s"] is None and "rosbag2 directories" in r["rosbags_skipped"]
    assert r["mcap_raw_messages"] == 250
