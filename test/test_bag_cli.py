"""`piano plot BAG_DIR` and `piano bag info` on a bag of batched observations, without a ROS graph:
each recorded copy's episodes become paths keyed as paths.npz (`train_E`, `eval_E`, `train_E_copyC`)."""

import os
import sys

if sys.prefix not in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep):
    os.environ["AMENT_PREFIX_PATH"] = os.pathsep.join(
        p for p in (os.environ.get("AMENT_PREFIX_PATH", ""), sys.prefix) if p)

import numpy as np
import pytest
from rclpy.serialization import serialize_message

from piano_bringup import bag_cli
from piano_bringup.cli_common import UserError
from piano_contract import codec
from piano_recorder.bag import BagWriter
from piano_recorder.qos import default_profile, dump_profiles
from piano_recorder.stamp import cdr_leading_stamp_ns

STEP = 100_000_000


def write_bag(folder, steps):
    """`steps`: (copies, episodes, steps, learning) per observation; x = 100 c + 10 episode + step."""
    bag = BagWriter(folder)
    qos = dump_profiles([default_profile()])
    bag.add_topic("/piano/observation", "piano_interfaces/msg/Observation", qos)
    writer = codec.ObservationWriter()
    for k, (copies, episodes, step, learning) in enumerate(steps):
        copies, episodes, step = (np.asarray(v, dtype=np.int64) for v in (copies, episodes, step))
        zero = np.zeros(len(copies), dtype=bool)
        x = 100.0 * copies + 10 * episodes + step
        learn = np.asarray(learning, dtype=bool)
        batch = codec.ObservationBatch(k * STEP, False, copies, episodes, step, x, x + 0.5, 0.0 * x,
                                       zero, zero, zero, zero, zero, learn, 0.0 * x, 0 * copies,
                                       np.ones((len(copies), 4, 5), dtype=np.float32))
        data = serialize_message(writer.fill(batch))
        bag.write("/piano/observation", data, 10**9 + k, cdr_leading_stamp_ns(data))
    bag.close()


def test_paths_of_each_copy(tmp_path):
    steps = [([0, 2], [0, 0], [k, k], [1, 1]) for k in range(3)]  # both copies, episode 0, 3 poses
    steps += [([0, 2], [1, 0], [0, 3], [1, 1])]  # copy 0 starts episode 1, copy 2 goes on
    steps += [([0], [2], [k], [0]) for k in range(2)]  # evaluation: copy 0 alone
    write_bag(tmp_path / "bag", steps)
    paths = bag_cli.bag_paths(tmp_path / "bag")
    assert sorted(paths) == ["eval_2", "train_0", "train_0_copy2", "train_1"]
    assert paths["train_0"][:, 0].tolist() == [0.0, 1.0, 2.0]
    assert paths["train_0_copy2"][:, 0].tolist() == [200.0, 201.0, 202.0, 203.0]
    assert paths["train_0_copy2"][:, 1].tolist() == [200.5, 201.5, 202.5, 203.5]
    assert paths["train_1"].shape == (1, 3) and paths["eval_2"][:, 0].tolist() == [20.0, 21.0]
    assert bag_cli.path_copies(paths) == [0, 2]
    assert sorted(bag_cli.copy_paths(paths, 2)) == ["train_0"]
    assert sorted(bag_cli.copy_paths(paths, 0)) == ["eval_2", "train_0", "train_1"]

    out = bag_cli.plot_bag(tmp_path / "bag", "open")
    assert out == tmp_path / "bag" / "trajectory.png" and out.stat().st_size > 10_000
    bag_cli.plot_bag(tmp_path / "bag", "open", copy=2)
    with pytest.raises(UserError, match="copy 1 is not in the bag"):
        bag_cli.plot_bag(tmp_path / "bag", "open", copy=1)
    with pytest.raises(UserError, match="scenario"):
        bag_cli.plot_bag(tmp_path / "bag")  # no run folder around it


def test_bag_info_lists_the_observations(tmp_path, capsys):
    import argparse

    write_bag(tmp_path / "bag", [([0], [0], [k], [1]) for k in range(4)])
    assert bag_cli.cmd_bag(argparse.Namespace(bag_command="info", folder=tmp_path / "bag")) == 0
    out = capsys.readouterr().out
    assert "/piano/observation" in out and "piano_interfaces/msg/Observation" in out and "4 msgs" in out
    assert bag_cli.cmd_bag(argparse.Namespace(bag_command="repair", folder=tmp_path / "nothing")) == 1
    assert capsys.readouterr().err.startswith("piano bag repair: error:")
    # the run's output folder, not its bag: one line that says where the bag is, nothing written there
    for command in ("info", "repair"):
        assert bag_cli.cmd_bag(argparse.Namespace(bag_command=command, folder=tmp_path)) == 1
        err = capsys.readouterr().err
        assert err == (f"piano bag {command}: error: {tmp_path} is not a bag folder: no metadata.yaml and no "
                       f".mcap file (the run's bag is {tmp_path / 'bag'})\n")
    assert not (tmp_path / "metadata.yaml").exists()
