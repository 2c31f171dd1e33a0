"""thermalbench release: the public dataset holds no ground truth of the held-out split, the private bundle scores
a submission as the whole dataset does, and every refusal leaves nothing behind."""

from __future__ import annotations

import csv
import shutil
from pathlib import Path

import pytest

from thermalbench.cli import main
from thermalbench.dataset import GROUND_TRUTH_COLUMNS, Dataset, FrameTable
from thermalbench.errors import ConfigError, DatasetError, OutputError
from thermalbench.harness.score import score_submission
from thermalbench.release import release
from thermalbench.verify import verify

from .helpers import HELD_OUT, oracle_submission, release_source


@pytest.fixture(scope="module")
def source(tmp_path_factory):
    return release_source(tmp_path_factory.mktemp("release_src"))


def _files(root: Path) -> set[str]:
    return {p.relative_to(root).as_posix() for p in root.rglob("*") if p.is_file()}


def _scores(report) -> dict:
    doc = report.to_json()
    return {k: doc[k] for k in ("trajectory", "depth", "loops", "average")}


def test_the_public_release_has_no_ground_truth_and_the_private_one_scores_the_same(source, tmp_path, capsys):
    pub, priv = tmp_path / "public", tmp_path / "gt"
    assert main(["release", str(source), "--public", str(pub), "--private", str(priv)]) == 0
    assert "2 held out: traj1, traj2" in capsys.readouterr().out
    assert verify(pub).ok and verify(priv).ok
    # training sequences: complete, the same bytes
    assert _files(pub / "train1") == _files(source / "train1")
    assert all((pub / "train1" / f).read_bytes() == (source / "train1" / f).read_bytes()
               for f in _files(source / "train1") if f != "manifest.json")
    for name in HELD_OUT:
        files = _files(pub / name)
        assert files == {"calib.yaml", "frames.csv", "manifest.json"} | {
            f for f in _files(source / name) if f.startswith(("thermal/raw/", "thermal/enhanced/"))}
        header = next(csv.reader((pub / name / "frames.csv").open()))
        assert header == ["index", "thermal_stamp_ns", "rgb_stamp_ns", "frozen", "duplicate", "gap_before", "blank"]
        assert not set(header) & set(GROUND_TRUTH_COLUMNS)
        seq = Dataset(pub).sequence(name)
        with pytest.raises(DatasetError, match="has no ground truth \\(no column 'pose_valid'\\); score against the "
                                               "private ground truth"):
            seq.frames["pose_valid"]
        assert len(seq) == len(Dataset(source).sequence(name))
        # the private bundle: what scoring reads, nothing a method needs
        assert _files(priv / name) == {"calib.yaml", "frames.csv", "poses.tum", "manifest.json"} | {
            f for f in _files(source / name) if f.startswith("depth/")}
        assert (priv / name / "poses.tum").read_bytes() == (source / name / "poses.tum").read_bytes()
    assert Dataset(priv).sequences == list(HELD_OUT) and Dataset(pub).split == Dataset(source).split
    # no file of the public dataset holds the held-out poses
    poses = {(source / n / "poses.tum").read_bytes()[:200] for n in HELD_OUT}
    assert not any(any(p in f.read_bytes() for p in poses) for f in pub.rglob("*") if f.is_file())

    sub = oracle_submission(source, tmp_path / "s")
    (sub / "trajectories" / "train1.tum").unlink()  # a submission is for the held-out sequences
    assert main(["validate", str(sub), "--dataset", str(pub)]) == 0  # the public dataset alone validates it
    full = score_submission(sub, source).report
    private = score_submission(sub, priv).report
    assert _scores(private) == _scores(full) and set(full.trajectory) == set(HELD_OUT) and full.depth
    assert main(["score", str(sub), "--gt", str(priv), "--json", str(tmp_path / "r.json")]) == 0
    # every file is its own: a write to the public calib.yaml leaves the private bundle's and the source's as they were
    inodes = [{f.stat().st_ino for f in root.rglob("*") if f.is_file()} for root in (source, pub, priv)]
    assert not (inodes[0] & inodes[1] or inodes[0] & inodes[2] or inodes[1] & inodes[2])
    calib = (priv / "traj1" / "calib.yaml").read_bytes()
    with open(pub / "traj1" / "calib.yaml", "r+b") as f:  # in place, as an editor that keeps the inode writes
        f.write(b"# edited\n")
    assert (priv / "traj1" / "calib.yaml").read_bytes() == calib == (source / "traj1" / "calib.yaml").read_bytes()


def test_a_track_may_allow_the_lidar(source, tmp_path):
    release(source, tmp_path / "p", tmp_path / "g", allow=["lidar"])
    lidar = {f for f in _files(source / "traj1") if f.startswith("lidar/")}
    assert lidar and lidar <= _files(tmp_path / "p" / "traj1")
    assert "lidar_stamp_ns" in next(csv.reader((tmp_path / "p" / "traj1" / "frames.csv").open()))
    assert verify(tmp_path / "p").ok


def _nothing_left(tmp_path: Path, *names: str) -> None:
    assert not [p for p in tmp_path.iterdir() if p.name.endswith(".partial") or p.name in names]


def test_refusals_name_the_problem_and_leave_nothing(source, tmp_path, capsys):
    pub, priv = tmp_path / "public", tmp_path / "gt"
    with pytest.raises(DatasetError, match=r"no sequences in a split 'val' to hold out \(splits: test \(2\), "
                                           r"train \(1\)\)"):
        release(source, pub, priv, split="val")
    with pytest.raises(ConfigError, match="release: cannot allow gnss; a track may allow lidar"):
        release(source, pub, priv, allow=["gnss"])
    with pytest.raises(OutputError, match="inside the dataset"):
        release(source, source / "public", priv)
    with pytest.raises(OutputError, match="must be two separate folders"):
        release(source, pub, pub / "gt")
    (tmp_path / "taken").mkdir()
    with pytest.raises(OutputError, match=r"taken: exists; a release is written to a new folder"):
        release(source, tmp_path / "taken", priv)
    _nothing_left(tmp_path, "public", "gt")

    tampered = tmp_path / "tampered"
    shutil.copytree(source, tampered)
    (tampered / "traj2" / "poses.tum").write_text("1 0 0 0 0 0 0 1\n")
    assert main(["release", str(tampered), "--public", str(pub), "--private", str(priv)]) == 2
    err = capsys.readouterr().err
    assert "does not verify, so it cannot be released:" in err and "poses.tum" in err and len(err.splitlines()) == 1
    _nothing_left(tmp_path, "public", "gt")

    release(source, pub, priv)
    with pytest.raises(DatasetError, match=r"traj1: already part of a release; release the whole dataset it came from"):
        release(pub, tmp_path / "p2", tmp_path / "g2")
    _nothing_left(tmp_path, "p2", "g2")


def test_a_public_frame_table_round_trips_and_a_partial_one_is_refused(tmp_path):
    full = FrameTable.from_records({"index": i, "thermal_stamp_ns": 10 + i, "pose_valid": True} for i in range(3))
    public = full.without_ground_truth(drop=("lidar_stamp_ns",))
    path = tmp_path / "frames.csv"
    path.write_text(public.to_csv())
    back = FrameTable.read(path)
    assert back.public and back.to_csv() == public.to_csv() and list(back["thermal_stamp_ns"]) == [10, 11, 12]
    assert "lidar_stamp_ns" not in back.columns and not FrameTable.read(path).extra
    for col in GROUND_TRUTH_COLUMNS:
        with pytest.raises(DatasetError, match=f"no column '{col}'"):
            back[col]
    # some ground-truth columns but not all: a damaged table, not a public one
    lines = full.to_csv().splitlines()
    cols = lines[0].split(",")
    keep = [i for i, c in enumerate(cols) if c != "pose_valid"]
    path.write_text("\n".join(",".join(r.split(",")[i] for i in keep) for r in lines) + "\n")
    with pytest.raises(DatasetError, match=r"frames.csv: missing column\(s\) pose_valid"):
        FrameTable.read(path)


def test_a_frames_csv_without_ground_truth_outside_a_release_is_named_by_verify(tmp_path):
    """A frames.csv lacking every ground-truth column reads like a public release's table; where the manifest records
    no release, verify says what is missing instead of pointing at a release that does not exist."""
    import csv

    src = release_source(tmp_path / "src")
    frames = src / "traj1" / "frames.csv"
    rows = list(csv.DictReader(frames.open()))
    keep = [c for c in rows[0] if c not in GROUND_TRUTH_COLUMNS]
    with frames.open("w", newline="") as f:
        w = csv.DictWriter(f, keep, extrasaction="ignore", lineterminator="\n")
        w.writeheader()
        w.writerows(rows)
    problems = verify(src).problems
    assert any(p.startswith(f"{frames}: missing column(s) pose_valid") and "records no release" in p
               for p in problems), problems
    assert not any("score against the private ground truth" in p for p in problems)
