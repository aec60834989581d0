"""Loads an exported dataset with LeRobot's own LeRobotDataset, offline, and checks it
against what the Rust test read from the recordings (tests/tests/lerobot_export.rs).

    check_dataset.py DATASET EXPECTED.json

EXPECTED holds the counts, fps, features and shapes, frames to compare exactly (joint angles
and force window, as f32), and optionally every 1 kHz force sample of the session with its
time, for the round trip. Prints one line per check; exits non-zero on the first mismatch.
"""

import json
import os
import sys

os.environ.setdefault("HF_HUB_OFFLINE", "1")

import numpy as np  # noqa: E402
import pyarrow.parquet as pq  # noqa: E402
from lerobot.datasets.compute_stats import aggregate_stats  # noqa: E402
from lerobot.datasets.lerobot_dataset import LeRobotDataset  # noqa: E402


def check_stats(root: str, ds: LeRobotDataset) -> None:
    """Each episode's statistics (the episodes file's stats/...) aggregate, by LeRobot's own
    aggregate_stats, to the dataset's (meta/stats.json), for every feature."""
    rows = pq.read_table(f"{root}/meta/episodes/chunk-000/file-000.parquet").to_pylist()
    per_episode = []
    for row in rows:
        stats = {}
        for key, value in row.items():
            if key.startswith("stats/"):
                _, feature, stat = key.split("/", 2)
                stats.setdefault(feature, {})[stat] = np.array(value)
        per_episode.append(stats)
    aggregated = aggregate_stats(per_episode)
    assert sorted(ds.meta.stats) == sorted(ds.features), sorted(ds.meta.stats)
    for feature, stats in ds.meta.stats.items():
        for stat in ["min", "max", "mean", "std", "count"]:
            got = np.asarray(aggregated[feature][stat], dtype=np.float64)
            want = np.asarray(stats[stat], dtype=np.float64)
            assert got.shape == want.shape, (feature, stat, got.shape, want.shape)
            assert np.allclose(got, want, rtol=1e-5, atol=1e-6), (feature, stat)


def main() -> None:
    root, expected_path = sys.argv[1], sys.argv[2]
    with open(expected_path) as f:
        exp = json.load(f)
    ds = LeRobotDataset("teleop/session", root=root)

    assert ds.num_frames == exp["frames"], (ds.num_frames, exp["frames"])
    assert ds.num_episodes == exp["episodes"], (ds.num_episodes, exp["episodes"])
    assert ds.fps == exp["fps"], (ds.fps, exp["fps"])
    assert ds.meta.robot_type == exp["robot_type"], ds.meta.robot_type
    assert ds.meta.video_keys == [] and ds.meta.camera_keys == [], ds.meta.camera_keys
    print(f"counts: {ds.num_frames} frames, {ds.num_episodes} episodes at {ds.fps} fps")

    names = sorted(ds.features)
    assert names == sorted(exp["features"]), (names, sorted(exp["features"]))
    item = ds[0]
    for key, shape in exp["shapes"].items():
        got = list(item[key].shape)
        assert got == shape, (key, got, shape)
        assert list(ds.features[key]["shape"]) == (shape or [1]), (key, ds.features[key])
    assert item["task"] == exp["task"], item["task"]
    print(f"features: {len(names)} with their shapes")
    check_stats(root, ds)
    print("stats: the episodes' aggregate (LeRobot's aggregate_stats) to the dataset's")

    episodes = ds.meta.episodes
    start = 0
    for ep in range(ds.num_episodes):
        row = episodes[ep]
        assert row["dataset_from_index"] == start, (ep, row["dataset_from_index"], start)
        first, last = ds[start], ds[row["dataset_to_index"] - 1]
        assert first["episode_index"].item() == ep and first["frame_index"].item() == 0
        assert last["frame_index"].item() == row["length"] - 1
        start = row["dataset_to_index"]
    assert start == ds.num_frames
    print(f"episodes: {ds.num_episodes}, each where its row says")
    for check in exp["frames_to_check"]:
        ep = check["episode"]
        index = episodes[ep]["dataset_from_index"] + check["frame"]
        frame = ds[index]
        assert frame["episode_index"].item() == ep
        assert frame["frame_index"].item() == check["frame"]
        assert abs(frame["timestamp"].item() - check["frame"] / ds.fps) < 1e-6
        q = frame["observation.state"][:7].numpy()
        want_q = np.array(check["q_rad"], dtype=np.float32)
        assert np.array_equal(q, want_q), (check["frame"], q, want_q)
        window = frame["observation.force_window"].numpy()
        want_w = np.array(check["force_window_n"], dtype=np.float32)
        assert np.array_equal(window, want_w), (check["frame"], window, want_w)
        valid = frame["observation.window_valid"].numpy()
        want_v = np.array(check["window_valid"], dtype=np.float32)
        assert np.array_equal(valid, want_v), (check["frame"], valid, want_v)
    print(f"frames: {len(exp['frames_to_check'])} equal the recording's samples")

    if "all_forces_n" in exp:
        start_ns = episodes[0]["teleop/master_clock_start_ns"]
        recorded = np.array(
            [f for t, f in zip(exp["all_tick_ns"], exp["all_forces_n"]) if t >= start_ns],
            dtype=np.float32,
        )
        table = ds.hf_dataset.with_format("numpy")
        windows = np.stack(table["observation.force_window"]).reshape(-1, 3)
        valid = np.stack(table["observation.window_valid"]).reshape(-1) == 1.0
        exported = windows[valid]
        assert exported.shape == recorded.shape, (exported.shape, recorded.shape)
        assert np.array_equal(exported, recorded), "the windows' samples are not the recording's"
        print(f"round trip: {len(recorded)} samples at 1 kHz, none dropped or repeated")


if __name__ == "__main__":
    main()
