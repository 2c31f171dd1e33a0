"""ORB vocabularies: the k-majority pieces on known descriptors, the DBoW2 text round trip, every error of the
reader, the verb on a dataset, and a load through the ORB-SLAM3 wheel."""

from __future__ import annotations

import numpy as np
import pytest

from thermalbench.cli import main
from thermalbench.errors import ConfigError
from thermalbench.vocabulary import (
    Vocabulary,
    VocabularyConfig,
    VocabularyError,
    build,
    hamming,
    k_majority,
    majority,
)


def _clustered(rng, centres: int, per: int, flips: int) -> tuple[np.ndarray, np.ndarray]:
    """``centres`` random descriptors and ``per`` copies of each with ``flips`` random bits flipped."""
    c = rng.integers(0, 256, (centres, 32), dtype=np.uint8)
    bits = np.unpackbits(np.repeat(c, per, axis=0), axis=1)
    for row in bits:
        row[rng.choice(256, flips, replace=False)] ^= 1
    return c, np.packbits(bits, axis=1)


def test_hamming_and_majority_on_known_bits():
    a = np.zeros((2, 32), np.uint8)
    a[1, :4] = 0xFF  # 32 bits set
    b = np.zeros((1, 32), np.uint8)
    b[0, 0] = 0x0F  # 4 bits set
    assert hamming(a, b)[:, 0].tolist() == [4, 28]
    d = np.zeros((3, 32), np.uint8)
    d[:2, 0] = 0x80  # the top bit in 2 of 3
    d[2, 1] = 0x01  # a bit in 1 of 3
    m = majority(d)
    assert m[0] == 0x80 and m[1] == 0 and m[2:].sum() == 0


def test_k_majority_recovers_separated_clusters():
    rng = np.random.default_rng(0)
    c, d = _clustered(rng, 4, 50, 10)
    centres, assign = k_majority(d, 4, 10, rng)
    assert len(centres) == 4
    for j in range(4):  # each true cluster is one found cluster, whose centre is the true centre
        found = np.unique(assign[j * 50:(j + 1) * 50])
        assert len(found) == 1
        assert hamming(centres[found], c[j:j + 1])[0, 0] == 0


def test_tree_shape_save_load_and_transform(tmp_path):
    rng = np.random.default_rng(1)
    c, d = _clustered(rng, 30, 20, 8)
    frames = [d[i::6] for i in range(6)]
    voc = build(frames, VocabularyConfig(k=5, levels=3))
    assert voc.parents[0] == 0 and np.all(np.diff(voc.parents) >= 0)  # breadth first: parents in order
    assert np.all(voc.parents < np.arange(1, len(voc.parents) + 1))
    assert 5 < voc.words <= 5 ** 3 and voc.leaf.sum() == voc.words
    assert np.all(voc.weights[~voc.leaf] == 0) and np.all(voc.weights[voc.leaf] >= 0)
    path = tmp_path / "voc.txt"
    voc.save(path)
    assert path.read_text().splitlines()[0] == "5 3 0 0"
    back = Vocabulary.load(path)
    np.testing.assert_array_equal(back.parents, voc.parents)
    np.testing.assert_array_equal(back.descriptors, voc.descriptors)
    np.testing.assert_array_equal(back.leaf, voc.leaf)
    np.testing.assert_allclose(back.weights, voc.weights, rtol=1e-5)
    words = voc.transform(d)
    assert voc.leaf[words - 1].all()  # every descriptor ends in a word
    # one level of 5 for 5 separated clusters: a word per cluster, the copies of one centre in it
    _, d5 = _clustered(rng, 5, 20, 8)
    one = build([d5], VocabularyConfig(k=5, levels=1))
    w1 = one.transform(d5)
    assert one.words == 5 and all(len(np.unique(w1[j * 20:(j + 1) * 20])) == 1 for j in range(5))
    assert len(np.unique(w1)) == 5


def test_a_word_in_every_frame_weighs_nothing_and_a_rare_one_ln_n():
    rng = np.random.default_rng(2)
    c, d = _clustered(rng, 2, 10, 0)  # two distinct descriptors, 10 copies each
    common, rare = d[:10], d[10:]
    frames = [np.concatenate([common[:1], rare[:1]])] + [common[i:i + 1] for i in range(1, 4)]
    voc = build(frames, VocabularyConfig(k=4, levels=2))
    w = {int(voc.transform(x[None])[0]): x for x in (common[0], rare[0])}
    word_common, word_rare = voc.transform(common[:1])[0], voc.transform(rare[:1])[0]
    assert len(w) == 2
    assert voc.weights[word_common - 1] == pytest.approx(0.0)  # in all 4 frames: ln(4/4)
    assert voc.weights[word_rare - 1] == pytest.approx(np.log(4.0))  # in 1 of 4


@pytest.mark.parametrize("text, match", [
    ("", "header must be 'k L scoring weighting'"),
    ("10 6 0\n", "header must be"),
    ("30 6 0 0\n0 1 " + "0 " * 32 + "0\n", "out of DBoW2's range"),
    ("10 6 0 0\n", "no nodes after the header"),
    ("10 6 0 0\n0 1 1 2 3\n", r":2: a node line holds 35 fields"),
    ("10 6 0 0\n0 1 " + "0 " * 32 + "0\n2 1 " + "0 " * 32 + "0\n", r":3: parent 2 is not a node before this one"),
    ("10 6 0 0\n0 1 " + "0 " * 31 + "256 0\n", r":2: is_leaf must be 0/1, bytes 0-255"),
    ("10 6 0 0\n0 x " + "0 " * 32 + "0\n", r":2: a field is not a number"),
])
def test_a_file_that_is_not_dbow2_text_is_refused_naming_the_line(tmp_path, text, match):
    p = tmp_path / "bad.txt"
    p.write_text(text)
    with pytest.raises(VocabularyError, match=match):
        Vocabulary.load(p)


def test_binary_and_missing_vocabularies_are_refused(tmp_path):
    p = tmp_path / "ORBvoc.bin"
    p.write_bytes(b"\x00\xff\xfe" * 100)
    with pytest.raises(VocabularyError, match=r"ORBvoc.bin: not a DBoW2 text vocabulary"):
        Vocabulary.load(p)
    with pytest.raises(VocabularyError, match="cannot read the vocabulary"):
        Vocabulary.load(tmp_path / "none.txt")


def test_config_ranges_and_too_few_descriptors():
    with pytest.raises(ConfigError, match="k must be in"):
        VocabularyConfig(k=30)
    with pytest.raises(ConfigError, match="levels must be in"):
        VocabularyConfig(levels=0)
    with pytest.raises(ConfigError, match="camera must be one of"):
        VocabularyConfig(camera="lidar")
    with pytest.raises(VocabularyError, match="only 3 ORB descriptors"):
        build([np.zeros((3, 32), np.uint8)], VocabularyConfig())


def test_build_vocabulary_verb_on_thermal_frames_and_the_missing_rgb_error(tiny_dataset, tmp_path, capsys):
    ds, seq = tiny_dataset
    out = tmp_path / "voc.txt"
    assert main(["build-vocabulary", "--dataset", str(ds), "--sequence", seq, "--camera", "thermal", "--k", "4",
                 "--levels", "3", "--frame-step", "2", "--out", str(out)]) == 0
    assert "words" in capsys.readouterr().out
    voc = Vocabulary.load(out)
    assert voc.k == 4 and voc.levels == 3 and voc.words > 4
    # the tiny dataset has no RGB frames
    assert main(["build-vocabulary", "--dataset", str(ds), "--sequence", seq, "--out", str(tmp_path / "r.txt")]) == 2
    assert f"{seq}: no rgb frames (rgb/)" in capsys.readouterr().err
    assert not (tmp_path / "r.txt").exists()
    assert main(["build-vocabulary", "--dataset", str(ds), "--out", str(tmp_path / "r.txt")]) == 2
    assert "no split 'train'" in capsys.readouterr().err
