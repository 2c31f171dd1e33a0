"""The evaluation server's policy (thermalbench.server.policy): an archive's entries checked from its central
directory before anything is unpacked, the coverage a scored sequence needs, and the public part of a score."""

from __future__ import annotations

import zipfile

import numpy as np
import pytest

from thermalbench.dataset import Dataset
from thermalbench.errors import ConfigError, SubmissionError
from thermalbench.harness.config import ServerPolicy, load_benchmark_config
from thermalbench.harness.score import score_submission
from thermalbench.harness.submission import open_submission, validate_submission
from thermalbench.server.policy import PUBLIC_KEYS, UNTRACKED, check_coverage, entry_budget, public_scores

from .helpers import META, H, W, make_bench, oracle_submission, submission_with, tum_lines

V3 = load_benchmark_config("ltd-v3")


@pytest.fixture(scope="module")
def bench(tmp_path_factory):
    return make_bench(tmp_path_factory.mktemp("policy") / "bench")


def _zip(path, entries: dict[str, bytes], top: str = "") -> str:
    import yaml

    with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as z:
        z.writestr(f"{top}meta.yaml", yaml.safe_dump(META))
        for name, data in entries.items():
            z.writestr(top + name, data)
    return str(path)


def _check(bench, path) -> None:
    with zipfile.ZipFile(path) as z:
        entry_budget(Dataset(bench), V3.server)(str(path), z.infolist())


def test_ltd_v3_has_ltd_v2s_numbers_and_a_server_policy():
    v2 = load_benchmark_config("ltd-v2")
    assert (V3.trajectory, V3.depth, V3.loops, V3.submission) == (v2.trajectory, v2.depth, v2.loops, v2.submission)
    assert v2.server is None and V3.server == ServerPolicy(0.9, 100.0, 1_000_000, 256, 4096, 65536)
    with pytest.raises(ConfigError, match=r"server policy: min_coverage 1.5 is not in \(0, 1\]"):
        ServerPolicy.from_dict({"min_coverage": 1.5, "max_compression_ratio": 100, "max_meta_bytes": 1,
                                "max_pose_line_bytes": 1, "max_loop_bytes_per_frame": 1, "max_depth_overhead_bytes": 1})


@pytest.mark.parametrize("top", ["", "mysub/"])
def test_a_full_submission_passes_the_budget_with_or_without_its_top_folder(bench, tmp_path, top):
    depth = np.full((H, W), 5.0, np.float32)
    import io

    buf = io.BytesIO()
    np.save(buf, depth)
    _check(bench, _zip(tmp_path / "ok.zip", {"trajectories/traj1.tum": tum_lines(bench).encode(),
                                             "trajectories/traj2.txt": b"1 0 0 0 0 1 0 0 0 0 1 0\n",
                                             "depth/traj1/000599.npy": buf.getvalue(),
                                             "loops/traj1.csv": b"query,match,score\n400,100,0.9\n",
                                             "run.json": b"{}"}, top))


@pytest.mark.parametrize(("name", "size", "message"), [
    ("notes.txt", 10, r"entry 'notes.txt' is not a file of a submission \(meta.yaml, run.json, trajectories"),
    ("__MACOSX/._meta.yaml", 10, r"entry '__MACOSX/._meta.yaml' is not a file of a submission"),
    ("trajectories/traj1.csv", 10, r"entry 'trajectories/traj1.csv' is not a file of a submission"),
    ("trajectories/train7.tum", 10, r"unknown sequence\(s\) train7; the dataset has traj1, traj2"),
    ("depth/train7/000001.png", 10, r"unknown sequence\(s\) train7; the dataset has traj1, traj2"),
    ("loops/x.csv", 10, r"unknown sequence\(s\) x; the dataset has traj1, traj2"),
    ("depth/traj1/000600.png", 10, r"entry 'depth/traj1/000600.png': depth maps are named by traj1: a frame index "
                                   r"of 0..599"),
    ("depth/traj1/x.png", 10, r"depth maps are named by traj1: a frame index of 0..599"),
    ("depth/traj1/000001.png", 2 * W * H + 65537, rf"entry 'depth/traj1/000001.png' unpacks to {2 * W * H + 65537} "
                                                   rf"bytes, more than sequence traj1's depth may need "
                                                   rf"\({2 * W * H + 65536} bytes; refused before unpacking\)"),
    ("trajectories/traj2.tum", 200 * 256 + 4097, r"more than sequence traj2's trajectories may need \(55296 bytes"),
    ("meta.yaml", 1_000_001, r"entry 'meta.yaml' unpacks to 1000001 bytes, more than the meta.yaml may need"),
])
def test_an_entry_outside_the_budget_is_refused_from_the_central_directory(bench, tmp_path, name, size, message):
    rng = np.random.default_rng(0)
    path = tmp_path / "a.zip"
    with zipfile.ZipFile(path, "w", zipfile.ZIP_STORED) as z:
        if name != "meta.yaml":
            z.writestr("meta.yaml", b"method: x\n")
        z.writestr(name, rng.integers(0, 256, size, dtype=np.uint8).tobytes())
    with pytest.raises(SubmissionError, match=message):
        _check(bench, path)


def test_a_folder_entry_outside_the_layout_and_a_ratio_above_the_servers_are_refused(bench, tmp_path):
    path = tmp_path / "d.zip"
    with zipfile.ZipFile(path, "w") as z:
        z.writestr("meta.yaml", b"method: x\n")
        z.writestr("depth/traj1/extra/", b"")
    with pytest.raises(SubmissionError, match=r"entry 'depth/traj1/extra/' is not a folder of a submission"):
        _check(bench, path)
    path = tmp_path / "r.zip"
    with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as z:
        z.writestr("meta.yaml", b"method: x\n")
        z.writestr("trajectories/traj1.tum", _sparse(150_000, 700))  # 100-200x: under the CLI's 200x, over the server's
    with pytest.raises(SubmissionError, match=r"r.zip: unpacks to 150010 bytes, 1\d\dx its compressed \d+, above the "
                                              r"server's limit of 100x"):
        _check(bench, path)


def test_a_refused_archive_unpacks_nothing(bench, tmp_path, monkeypatch):
    """The budget runs before extraction: with it, open_submission refuses and no entry is opened."""
    path = _zip(tmp_path / "u.zip", {"trajectories/train7.tum": b"1 0 0 0 0 0 0 1\n"})
    opened = []
    real_open = zipfile.ZipFile.open
    monkeypatch.setattr(zipfile.ZipFile, "open", lambda self, *a, **k: opened.append(a) or real_open(self, *a, **k))
    with pytest.raises(SubmissionError, match=r"u.zip: unknown sequence\(s\) train7"):
        with open_submission(path, V3.submission, entry_budget(Dataset(bench), V3.server)):
            pass
    assert opened == []


def _sparse(n: int, every: int) -> bytes:
    """Zeros with a random byte about every ``every``: deflates about ``every / 5`` times."""
    rng = np.random.default_rng(1)
    a = np.zeros(n, np.uint8)
    a[rng.integers(0, n, n // every)] = rng.integers(1, 256, n // every)
    return a.tobytes()


def _mk(p):
    p.mkdir()
    return p


def test_coverage_under_the_policys_share_is_refused_for_trajectories_and_depth(bench, tmp_path):
    ds = Dataset(bench)
    sub = submission_with(_mk(tmp_path / "a"), {"trajectories/traj2.tum": tum_lines(bench, "traj2", n=179)})
    with pytest.raises(SubmissionError, match=r"trajectories/traj2.tum: 179 poses cover 89.5 % of the sequence's 200 "
                                              r"frames; the server scores a sequence's trajectory only where it "
                                              r"covers at least 90 % of its frames \(ltd-v3's server.min_coverage\)"):
        check_coverage(validate_submission(sub, ds), ds, V3.server, "ltd-v3")
    sub = submission_with(_mk(tmp_path / "b"), {"trajectories/traj2.tum": tum_lines(bench, "traj2", n=180)})
    check_coverage(validate_submission(sub, ds), ds, V3.server, "ltd-v3")  # exactly 90 %
    full = oracle_submission(bench, tmp_path / "c")  # 10 depth maps of traj1's 600 frames
    with pytest.raises(SubmissionError, match=r"depth/traj1/: 10 depth maps cover 1.7 % of the sequence's 600 frames"):
        check_coverage(validate_submission(full, ds), ds, V3.server, "ltd-v3")


def test_the_public_scores_hold_no_track_and_no_count_that_depends_on_the_ground_truth(bench, tmp_path):
    doc = score_submission(oracle_submission(bench, tmp_path), bench, "ltd-v3").report.to_json()
    assert doc["trajectory"]["traj1"]["track"]["gt"] and doc["trajectory"]["traj1"]["pairs"] == 595
    pub = public_scores(doc)
    for task in ("trajectory", "depth", "loops"):
        assert pub[task] and all(set(m) <= PUBLIC_KEYS[task] for m in pub[task].values())
        assert set(pub["average"][task]) <= PUBLIC_KEYS[task]
        assert {k: v for k, v in doc[task]["traj1"].items() if k in PUBLIC_KEYS[task] and not isinstance(v, dict)} == \
            {k: v for k, v in pub[task]["traj1"].items() if not isinstance(v, dict)}  # the aggregates, unchanged
    assert "pairs" not in pub["trajectory"]["traj1"]["rpe_by_distance"]["10"]
    assert all("images" not in b for b in pub["depth"]["traj1"]["by_range"].values())
    untracked = {"failed": "2 poses matched, 3 needed", "estimated_poses": 2, "matched_poses": 2, "completeness": 0.01}
    assert public_scores(doc | {"trajectory": {"traj2": untracked}})["trajectory"] == {"traj2": {"failed": UNTRACKED}}
