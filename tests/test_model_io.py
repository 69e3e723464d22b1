"""Model files: save -> load gives the same predictions for every kind; damaged or foreign files fail typed."""

from __future__ import annotations

import importlib.util
import io
import json
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest

from lfo_learner.data.traces import Trace
from lfo_learner.errors import (
    ModelArraysError,
    ModelFileCorruptError,
    ModelFileError,
    ModelFileKindError,
    ModelFileNotFoundError,
    ModelFormatVersionError,
    NotAModelFileError,
    NotFittedError,
    UnknownModelKindError,
    UnsafeModelFileError,
)
from lfo_learner.models.gru import gru_available
from lfo_learner.models.io import FORMAT_VERSION, META_KEY, load_model, save_model
from lfo_learner.models.registry import make_model

A = 5
REPO = Path(__file__).resolve().parent.parent
HAS_DBN = importlib.util.find_spec("lfo_learner.models.dbn") is not None
FEATURES = tuple(f"f{i}" for i in range(6))
ACTIONS = ("up", "down", "left", "right", "stand")


def sticky_trace(seed: int, T: int = 200) -> Trace:
    """Actions that mostly repeat and react to feature 0; carries expert probabilities for the Oracle."""
    rng = np.random.default_rng(seed)
    x = rng.integers(0, 2, (T, 6))
    y = np.zeros(T, dtype=np.int64)
    probs = np.zeros((T, A))
    for t in range(T):
        p = np.full(A, 0.05)
        p[4 if x[t, 0] else (y[t - 1] if t else 0)] += 0.75
        probs[t] = p
        y[t] = rng.choice(A, p=p)
    return Trace(
        x=x, y=y, x_cards=(2,) * 6, n_actions=A, feature_names=FEATURES, action_names=ACTIONS, oracle_probs=probs
    )


TRAIN = [sticky_trace(s) for s in range(3)]
TEST = sticky_trace(99, T=120)

KINDS = {
    "bn": {"alpha": 0.5},
    "bnk": {"k": 3},
    "bnk2": {},
    "nn": {"max_iter": 80},
    "nnk2": {"max_iter": 80, "activation": "tanh"},
    "gru": {"epochs": 2, "hidden": 6},
    "oracle": {},
    "lfodbn": {"n_states": 2, "n_iter": 3, "n_restarts": 1},
    "iohmm": {"n_states": 2, "n_iter": 3, "n_restarts": 1},
}


def _skip_unavailable(kind: str) -> None:
    if kind == "gru" and not gru_available():
        pytest.skip("PyTorch not installed (pip install torch==2.13.0)")
    if kind in ("lfodbn", "iohmm") and not HAS_DBN:
        pytest.skip("lfo_learner.models.dbn not written yet")


@pytest.fixture(scope="module")
def bnk_file(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("models") / "bnk.npz"
    save_model(make_model("bnk2").fit(TRAIN), path)
    return path


@pytest.fixture(scope="module")
def nn_file(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("models") / "nn.npz"
    save_model(make_model("nn", max_iter=50).fit(TRAIN), path)
    return path


def _rewrite(src: Path, dst: Path, edit_meta=None, edit_arrays=None, pickle_ok: bool = False) -> Path:
    """Copy a model file, changing its metadata and/or arrays (the way another tool or version would)."""
    with np.load(src, allow_pickle=False) as npz:
        arrays = {n: npz[n] for n in npz.files}
    meta = json.loads(arrays.pop(META_KEY).tobytes().decode("utf-8"))
    if edit_meta:
        edit_meta(meta)
    if edit_arrays:
        edit_arrays(arrays)
    blob = np.frombuffer(json.dumps(meta).encode("utf-8"), dtype=np.uint8)
    with open(dst, "wb") as fh:
        np.savez_compressed(fh, **{META_KEY: blob}, **arrays)
    return dst


# --- round trips -------------------------------------------------------------------------------------------
@pytest.mark.parametrize("kind", list(KINDS))
def test_save_load_gives_identical_predictions(kind, tmp_path):
    _skip_unavailable(kind)
    model = make_model(kind, **KINDS[kind]).fit(TRAIN)
    path = save_model(
        model, tmp_path / f"{kind}.npz", feature_spec={"extractor": "scan8"}, metadata={"bags": ["a.mcap"]}
    )
    loaded, info = load_model(path)
    assert type(loaded) is type(model) and loaded.get_config() == model.get_config()
    assert info["format"] == "lfo-model" and info["format_version"] == FORMAT_VERSION and info["kind"] == model.kind
    assert info["feature_spec"] == {"extractor": "scan8"} and info["metadata"]["bags"] == ["a.mcap"]
    assert {"saved_at", "lfo_version"} <= set(info["metadata"])
    assert loaded.x_cards_ == (2,) * 6 and loaded.n_actions_ == A
    assert info["feature_names"] == list(FEATURES) and info["action_names"] == list(ACTIONS)
    # to rounding: the compiled forward pass's last bit can follow the arrays' memory alignment
    np.testing.assert_allclose(loaded.predict_proba_trace(TEST), model.predict_proba_trace(TEST), rtol=1e-12, atol=0)
    if kind != "oracle":
        f = loaded.make_filter()
        f.reset()
        got = []
        for t in range(len(TEST)):
            got.append(f.predict(TEST.x[t]))
            f.update(int(TEST.y[t]))
        np.testing.assert_allclose(np.array(got), model.predict_proba_trace(TEST), atol=1e-12)
    # every array is stored as listed, nothing else, and no pickle anywhere
    with zipfile.ZipFile(path) as zf:
        assert sorted(n[:-4] for n in zf.namelist()) == sorted([META_KEY, *info["arrays"]])


#: Makes ``import torch`` fail as if PyTorch were not installed. (Not ``sys.modules["torch"] = None``: scipy, which
#: scikit-learn imports, reads ``sys.modules["torch"].Tensor`` whenever the key is present.)
_NO_TORCH = (
    "import sys\n"
    "class _NoTorch:\n"
    "    def find_spec(self, name, path=None, target=None):\n"
    "        if name.split('.')[0] == 'torch':\n"
    "            raise ModuleNotFoundError(\"No module named 'torch'\", name='torch')\n"
    "sys.meta_path.insert(0, _NoTorch())\n"
)


def test_saved_gru_predicts_without_torch(tmp_path):
    _skip_unavailable("gru")
    model = make_model("gru", epochs=2, hidden=6).fit(TRAIN)
    save_model(model, tmp_path / "gru.npz")
    np.save(tmp_path / "x.npy", TEST.x)
    np.save(tmp_path / "y.npy", TEST.y)
    np.save(tmp_path / "expected.npy", model.predict_proba_trace(TEST))
    code = _NO_TORCH + (
        "import numpy as np\n"
        "from lfo_learner.models.io import load_model\n"
        "from lfo_learner.data.traces import Trace\n"
        f"d = {str(tmp_path)!r}\n"
        "m, _ = load_model(d + '/gru.npz')\n"
        "tr = Trace(x=np.load(d + '/x.npy'), y=np.load(d + '/y.npy'), x_cards=(2,) * 6, n_actions=5)\n"
        "assert np.array_equal(m.predict_proba_trace(tr), np.load(d + '/expected.npy'))\n"
        "print('ok')\n"
    )
    env_path = ":".join(str(REPO / "src" / p) for p in ("lfo_msgs_py", "lfo_sim", "lfo_learner"))
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, env={"PYTHONPATH": env_path}, timeout=60
    )
    assert out.returncode == 0 and out.stdout.strip() == "ok", out.stderr


def test_save_writes_exactly_the_given_path_atomically(tmp_path):
    model = make_model("bn").fit(TRAIN)
    path = save_model(model, tmp_path / "sub" / "model.lfo")
    assert path == tmp_path / "sub" / "model.lfo" and path.is_file()
    assert sorted(p.name for p in path.parent.iterdir()) == ["model.lfo"]  # no temp file left behind
    _, info = load_model(path)
    assert info["metadata"]["fit_stats"]["n_steps"] == 600


def test_saving_an_unfitted_model_fails():
    with pytest.raises(NotFittedError, match="fit"):
        save_model(make_model("bnk2"), "/nonexistent/never.npz")


# --- damaged and foreign files -----------------------------------------------------------------------------
def test_missing_file_and_directory(tmp_path):
    with pytest.raises(ModelFileNotFoundError, match="no such file"):
        load_model(tmp_path / "nope.npz")
    with pytest.raises(ModelFileNotFoundError, match="not a regular file"):
        load_model(tmp_path)


def test_files_that_are_not_npz(tmp_path):
    (tmp_path / "empty.npz").write_bytes(b"")
    (tmp_path / "text.npz").write_text("name: 8x8\n####\n")
    np.save(tmp_path / "plain.npy", np.arange(3))
    for name in ("empty.npz", "text.npz", "plain.npy"):
        with pytest.raises(ModelFileCorruptError, match="not an npz archive"):
            load_model(tmp_path / name)


@pytest.mark.parametrize("fraction", [0.05, 0.3, 0.5, 0.8, 0.99])
def test_truncated_file_is_rejected(bnk_file, tmp_path, fraction):
    data = bnk_file.read_bytes()
    cut = tmp_path / "cut.npz"
    cut.write_bytes(data[: int(len(data) * fraction)])
    with pytest.raises(ModelFileCorruptError, match="truncated or corrupted"):
        load_model(cut)


def test_corrupted_array_bytes_fail_the_checksum(bnk_file, tmp_path):
    data = bytearray(bnk_file.read_bytes())
    with zipfile.ZipFile(bnk_file) as zf:
        info = max(zf.infolist(), key=lambda i: i.compress_size)  # the biggest array's compressed bytes
    name_len = len(info.filename.encode())
    start = info.header_offset + 30 + name_len + len(info.extra)  # data follows the local header
    for off in (start + info.compress_size // 2, start + info.compress_size - 8):
        bad = bytearray(data)
        bad[off] ^= 0xFF
        path = tmp_path / "bad.npz"
        path.write_bytes(bytes(bad))
        with pytest.raises(ModelFileCorruptError):
            load_model(path)


def test_random_byte_flips_never_escape_as_untyped_errors_or_wrong_predictions(nn_file, tmp_path):
    good, _ = load_model(nn_file)
    expected = good.predict_proba_trace(TEST)
    data = nn_file.read_bytes()
    rng = np.random.default_rng(0)
    failures = 0
    for off in rng.choice(len(data), size=60, replace=False):
        bad = bytearray(data)
        bad[off] ^= 1 << int(rng.integers(8))
        path = tmp_path / "flip.npz"
        path.write_bytes(bytes(bad))
        try:
            model, _ = load_model(path)
        except ModelFileError:
            failures += 1
            continue
        # a flip in a field zip does not check (e.g. a timestamp) is harmless: the data is CRC-protected
        np.testing.assert_allclose(model.predict_proba_trace(TEST), expected, rtol=1e-12, atol=0)
    assert failures > 30


def test_other_format_version_is_rejected_with_the_supported_versions(bnk_file, tmp_path):
    for version, hint in ((2, "upgrade lfo"), (0, "re-train")):
        path = _rewrite(
            bnk_file, tmp_path / f"v{version}.npz", edit_meta=lambda m, v=version: m.update(format_version=v)
        )
        with pytest.raises(
            ModelFormatVersionError, match=rf"format_version {version}; this lfo reads version\(s\) 1: {hint}"
        ):
            load_model(path)


def test_npz_with_pickled_data_is_rejected(bnk_file, tmp_path):
    path = _rewrite(bnk_file, tmp_path / "pickle.npz")
    with np.load(path) as npz:
        arrays = {n: npz[n] for n in npz.files}
    arrays["payload"] = np.array([{"evil": "object"}], dtype=object)
    with open(path, "wb") as fh:
        np.savez(fh, **arrays)  # savez pickles object arrays
    with pytest.raises(UnsafeModelFileError, match="pickled"):
        load_model(path)


def test_npz_that_is_not_an_lfo_model(bnk_file, tmp_path):
    plain = tmp_path / "plain.npz"
    np.savez_compressed(plain, weights=np.zeros(3))
    with pytest.raises(NotAModelFileError, match="without lfo model metadata"):
        load_model(plain)
    other = _rewrite(bnk_file, tmp_path / "other.npz", edit_meta=lambda m: m.update(format="keras"))
    with pytest.raises(NotAModelFileError, match="not an lfo model file"):
        load_model(other)
    garbled = tmp_path / "garbled.npz"
    buf = io.BytesIO()
    np.savez_compressed(buf, **{META_KEY: np.frombuffer(b"\xff{not json", dtype=np.uint8)})
    garbled.write_bytes(buf.getvalue())
    with pytest.raises(NotAModelFileError, match="unreadable model metadata"):
        load_model(garbled)


def test_unknown_kind_and_bad_config_in_file(bnk_file, tmp_path):
    path = _rewrite(bnk_file, tmp_path / "kind.npz", edit_meta=lambda m: m.update(kind="transformer"))
    with pytest.raises(ModelFileKindError, match="unknown model kind 'transformer'") as exc:
        load_model(path)
    assert isinstance(exc.value, UnknownModelKindError)
    path = _rewrite(bnk_file, tmp_path / "cfg.npz", edit_meta=lambda m: m["config"].update(depth=3))
    with pytest.raises(ModelFileKindError, match="takes no parameter depth"):
        load_model(path)


def test_missing_unexpected_and_misshapen_arrays(bnk_file, nn_file, tmp_path):
    path = _rewrite(bnk_file, tmp_path / "missing.npz", edit_arrays=lambda a: a.pop("counts_2"))
    with pytest.raises(ModelArraysError, match=r"missing \['counts_2'\]"):
        load_model(path)
    path = _rewrite(bnk_file, tmp_path / "extra.npz", edit_arrays=lambda a: a.update(junk=np.zeros(2)))
    with pytest.raises(ModelArraysError, match=r"unexpected \['junk'\]"):
        load_model(path)
    path = _rewrite(nn_file, tmp_path / "shape.npz", edit_arrays=lambda a: a.update(coef_0=np.zeros((7, 10))))
    with pytest.raises(ModelArraysError, match=r"coef \(7, 10\).*expected \(6, 10\)"):
        load_model(path)
    path = _rewrite(bnk_file, tmp_path / "counts.npz", edit_arrays=lambda a: a.update(counts_1=a["counts_1"][:, :3]))
    with pytest.raises(ModelArraysError, match="do not match"):
        load_model(path)
    path = _rewrite(bnk_file, tmp_path / "strings.npz", edit_arrays=lambda a: a.update(keys_1=np.array(["a"])))
    with pytest.raises(ModelArraysError, match="non-numeric"):
        load_model(path)
