"""The model store: round trips, reuse (the paper's transfer), integrity, and no code on load."""

from __future__ import annotations

import io
import json
import os
import zipfile

import numpy as np
import pytest
import skops.io as sio
from conftest import FIXTURES

from ichain_cli.errors import StoreError
from ichain_cli.learn.estimators import classifier, regressor
from ichain_cli.learn.fit import learn, predict
from ichain_cli.learn.segment import segment
from ichain_cli.logs.reader import iter_episodes
from ichain_cli.record import record_demonstrations
from ichain_cli.resources import data_dir
from ichain_cli.sim.registry import make_simulator
from ichain_cli.spec import load_pipeline
from ichain_cli.store.allowlist import ALLOWED_TYPES
from ichain_cli.store.store import MANIFEST, manifest_checksum, open_store, save_store


@pytest.fixture(scope="module")
def slider_store(tmp_path_factory):
    """A store learned from babbling logs of the user slider simulator (hand -> block, block += 0.1 hand)."""
    import sys
    sys.path.insert(0, str(FIXTURES))
    root = tmp_path_factory.mktemp("slider")
    p = load_pipeline(FIXTURES / "slider.yaml")
    record_demonstrations(make_simulator("usersim:Slider"), p, root / "logs", episodes=3, seed=0, steps=60)
    seg = segment(p, iter_episodes([root / "logs"], p))
    result = learn(p, seg)
    store = save_store(root / "store", result.manifest, result.blobs)
    return p, seg, store


def test_round_trip_predicts_what_was_fitted(slider_store):
    p, seg, store = slider_store
    reopened = open_store(store.root)
    entry = reopened.manifest.edges["hand/block"].models["forward"]
    ts = seg.edges["hand/block"].forward
    pred = predict(reopened.model(entry), entry, ts.x)
    # block(t+1) = block(t) + 0.1 * hand(t+1) + noise 0.01: learned from data, not from the equation
    assert np.sqrt(np.mean((pred - ts.y) ** 2)) == pytest.approx(0.01, rel=0.35)
    assert entry.noise_covariance[0][0] == pytest.approx(1e-4, rel=0.5)
    assert entry.metrics["r2"]["block.x[t+1]"] > 0.99
    inverse = reopened.manifest.edges["hand/block"].models["inverse"]
    assert inverse.metrics["effect_rmse"]["block.x[t+1]"] < 0.02


def test_no_model_file_is_a_pickle(slider_store):
    _, _, store = slider_store
    files = list((store.root / "models").iterdir())
    assert files
    for f in files:
        assert zipfile.is_zipfile(f) and f.suffix == ".skops"
        assert not f.read_bytes().startswith(b"\x80")  # pickle protocol header


def test_relearning_the_same_data_reuses_everything(slider_store, tmp_path):
    p, seg, store = slider_store
    again = learn(p, seg, previous=store.manifest, exists=lambda e: (store.root / e.file).is_file(), load=store.model)
    assert again.fitted == [] and not again.blobs
    assert all(e.reused for e in again.manifest.edges.values())
    refit = learn(p, seg, previous=store.manifest, refit=True)
    assert refit.reused == [] and refit.fitted


def test_a_changed_estimator_is_refit(slider_store):
    p, seg, store = slider_store
    data = p.model_dump(by_alias=True)
    data["interactions"][0]["estimator"] = {"forward": "knn"}
    from ichain_cli.spec import pipeline_from_dict
    changed = pipeline_from_dict(data, source=FIXTURES / "slider.yaml")
    result = learn(changed, seg, previous=store.manifest, exists=lambda e: True, load=store.model)
    assert "hand/block forward" in result.fitted and "hand/block inverse" in result.reused
    assert result.manifest.edges["hand/block"].models["forward"].estimator == "knn"


def _copy(store, dest):
    import shutil
    shutil.copytree(store.root, dest)
    return dest


def test_a_changed_byte_in_a_model_file_is_refused(slider_store, tmp_path):
    root = _copy(slider_store[2], tmp_path / "s")
    store = open_store(root)
    entry = store.manifest.edges["hand/block"].models["forward"]
    path = root / entry.file
    data = bytearray(path.read_bytes())
    data[len(data) // 2] ^= 0x01
    path.write_bytes(bytes(data))
    with pytest.raises(StoreError) as info:
        open_store(root).verify()
    assert str(path) in str(info.value) and "sha256 mismatch" in str(info.value)


def test_an_edited_manifest_is_refused(slider_store, tmp_path):
    root = _copy(slider_store[2], tmp_path / "s")
    payload = json.loads((root / MANIFEST).read_text())
    payload["edges"]["hand/block"]["models"]["forward"]["n_samples"] = 1
    (root / MANIFEST).write_text(json.dumps(payload))
    with pytest.raises(StoreError, match="manifest.json: manifest was changed since it was written"):
        open_store(root)
    (root / MANIFEST).write_text("{not json")
    with pytest.raises(StoreError, match="not readable JSON"):
        open_store(root)
    with pytest.raises(StoreError, match="no model store here"):
        open_store(tmp_path / "empty")


def _plant(root, data: bytes, role: str = "forward") -> str:
    """Write `data` as hand/block's `role` model file and re-seal the manifest as an attacker would: every
    sha256 and the checksum recomputed. Returns the file's digest."""
    import hashlib

    payload = json.loads((root / MANIFEST).read_text())
    entry = payload["edges"]["hand/block"]["models"][role]
    digest = hashlib.sha256(data).hexdigest()
    (root / "models" / f"{digest}.skops").write_bytes(data)
    entry["file"], entry["sha256"] = f"models/{digest}.skops", digest
    payload["checksum"] = manifest_checksum(payload)
    (root / MANIFEST).write_text(json.dumps(payload))
    return digest


def test_a_planted_malicious_model_file_is_refused(slider_store, tmp_path):
    """An attacker who rewrites a model file and fixes up every checksum still cannot make it run code."""
    root = _copy(slider_store[2], tmp_path / "s")
    _plant(root, sio.dumps({"model": os.system}))   # a skops file that would hand back os.system
    store = open_store(root)
    with pytest.raises(StoreError, match="holds types ichain does not write: \\['posix.system'\\]"):
        store.model(store.manifest.edges["hand/block"].models["forward"])


def _planted(make, columns: int):
    """A model skops trusts by default, fitted on `columns` inputs -> 1 output (the slider's inverse: 2 -> 1)."""
    rng = np.random.default_rng(0)
    return make().fit(rng.normal(size=(30, columns)), rng.normal(size=30))


@pytest.mark.parametrize("make, columns, message", [
    (lambda: __import__("sklearn.cluster", fromlist=["KMeans"]).KMeans(2, n_init=1), 2,
     "the inverse model holds a KMeans, not a regressor"),
    (lambda: __import__("sklearn.dummy", fromlist=["DummyRegressor"]).DummyRegressor(), 2,
     "the inverse model holds a DummyRegressor where estimator 'polynomial' makes a Ridge"),
    (lambda: regressor("polynomial", {}, 3, 30)[0], 3, "the inverse model takes 3 inputs, its entry names 2"),
])
def test_a_model_of_another_type_or_shape_than_its_entry_is_refused_on_loading(slider_store, tmp_path, make, columns,
                                                                                 message):
    """Types skops trusts by default load without complaint: each model is checked against what its entry says
    (family, inputs, outputs) — by `store show --verify` and by every command that loads it."""
    from typer.testing import CliRunner

    from ichain_cli.cli import app
    from ichain_cli.store.store import dump_model

    root = _copy(slider_store[2], tmp_path / "s")
    estimator = slider_store[2].manifest.edges["hand/block"].models["inverse"].estimator
    if estimator != "polynomial":
        pytest.skip(f"the slider's inverse is {estimator}")
    digest = _plant(root, dump_model(_planted(make, columns)), "inverse")
    result = CliRunner().invoke(app, ["store", "show", str(root), "--verify"])
    assert result.exit_code == 2 and message in result.stderr and result.stderr.count("\n") == 1
    assert f"{digest}.skops" in result.stderr and "Traceback" not in result.output


def test_a_model_file_that_unpacks_past_the_limit_is_refused_unpacked(slider_store, tmp_path):
    """A zip bomb: 1.1 GiB of zeros deflated to about a MB. Refused from the archive's directory, before skops
    would unpack it into memory."""
    root = _copy(slider_store[2], tmp_path / "s")
    bomb = io.BytesIO()
    with zipfile.ZipFile(bomb, "w", compression=zipfile.ZIP_DEFLATED, compresslevel=1) as z:
        info = zipfile.ZipInfo("1.npy")
        info.compress_type = zipfile.ZIP_DEFLATED
        with z.open(info, "w", force_zip64=True) as member:
            zeros = bytes(64 << 20)
            for _ in range(18):
                member.write(zeros)
        z.writestr("schema.json", "{}")
    assert len(bomb.getvalue()) < 8 << 20
    _plant(root, bomb.getvalue())
    with pytest.raises(StoreError, match=r"model file unpacks to 1\.1 GiB \(at most 1 GiB; [0-9.]+ MiB packed\)"):
        open_store(root).verify()


def test_every_stored_model_of_a_learned_store_passes_its_check(slider_store):
    open_store(slider_store[2].root).verify()


@pytest.mark.parametrize("name", ["polynomial", "knn", "gradient_boosting", "gaussian_process", "decision_tree"])
def test_every_estimator_round_trips_within_the_allow_list(name):
    rng = np.random.default_rng(0)
    X = rng.normal(size=(40, 3))
    Y = np.c_[X[:, 0] + X[:, 1] ** 2, X[:, 2]]
    for make, target in ((regressor, Y), (classifier, X[:, 0] > 0.2)):
        if make is classifier and name == "polynomial":
            continue
        model = make(name if make is regressor else ("logistic" if name == "polynomial" else name), {}, 3, 40)[0]
        model.fit(X, target)
        data = sio.dumps(model)
        assert set(sio.get_untrusted_types(data=data)) <= ALLOWED_TYPES
        loaded = sio.loads(data, trusted=sorted(set(sio.get_untrusted_types(data=data))))
        np.testing.assert_allclose(loaded.predict(X), model.predict(X))


def test_a_type_outside_the_allow_list_is_refused_after_models_of_its_kind_were_passed():
    """dump_model audits once per type signature: a model that names one more type (a class of another module,
    a function) is audited afresh and refused."""
    import operator

    from sklearn.compose import TransformedTargetRegressor
    from sklearn.preprocessing import StandardScaler

    from ichain_cli.store.store import dump_model

    class OwnScaler(StandardScaler):
        pass

    rng = np.random.default_rng(0)
    X, y = rng.normal(size=(40, 2)), rng.normal(size=40)
    plain = regressor("polynomial", {}, 2, 40)[0].fit(X, y)
    dump_model(plain)
    dump_model(regressor("polynomial", {}, 2, 40)[0].fit(X, 2 * y))     # the same kind: audited already
    own = TransformedTargetRegressor(regressor=plain.regressor, transformer=OwnScaler()).fit(X, y)
    with pytest.raises(StoreError, match="outside ichain's allow-list: .*OwnScaler"):
        dump_model(own)
    negated = TransformedTargetRegressor(regressor=plain.regressor, func=operator.neg, inverse_func=operator.neg,
                                         check_inverse=False).fit(X, y)
    with pytest.raises(StoreError, match="outside ichain's allow-list: \\['_operator.neg'\\]"):
        dump_model(negated)


@pytest.mark.parametrize("name", ["polynomial", "knn", "gradient_boosting", "gaussian_process", "decision_tree", "mlp"])
def test_the_same_fit_gives_the_same_model_bytes_at_any_time(name, monkeypatch):
    """skops names nodes by id() and stamps zip entries with the time: dump_model's bytes depend on the model
    alone, so a refit of the same data lands on the same content address. They still load and predict."""
    import time

    from ichain_cli.store.store import dump_model, load_model

    rng = np.random.default_rng(1)
    X = rng.normal(size=(60, 3))
    Y = np.c_[X[:, 0] - X[:, 1], X[:, 2] ** 2]
    first = regressor(name, {}, 3, 60)[0].fit(X, Y)
    data = dump_model(first)
    monkeypatch.setattr(time, "time", lambda: 2_000_000_000.0)       # another day, other objects
    again = dump_model(regressor(name, {}, 3, 60)[0].fit(X, Y))
    assert again == data
    assert all(info.date_time == (1980, 1, 1, 0, 0, 0) for info in zipfile.ZipFile(io.BytesIO(data)).infolist())
    np.testing.assert_allclose(load_model(data, "m.skops").predict(X), first.predict(X))


def test_refitting_the_same_data_writes_the_same_model_files(slider_store, tmp_path):
    p, seg, store = slider_store
    refit = learn(p, seg, previous=store.manifest, refit=True)
    models = [path for path in refit.blobs if path.endswith(".skops")]
    assert refit.fitted and models and all((store.root / path).is_file() for path in models)   # the same addresses


def test_saving_drops_files_no_longer_referenced(slider_store, tmp_path):
    p, seg, _ = slider_store
    root = tmp_path / "s"
    first = learn(p, seg)
    save_store(root, first.manifest, first.blobs)
    stray = root / "models" / ("ab" * 32 + ".skops")          # a model an older manifest named
    stray.write_bytes(b"no longer referenced")
    crashed = root / "models" / f".{'cd' * 32}.skops.4242.tmp"  # a write a crashed run left
    crashed.write_bytes(b"half")
    mine = root / "models" / "notes.txt"                     # not the store's: never deleted
    mine.write_text("keep")
    store = save_store(root, first.manifest, {})
    assert not stray.exists() and not crashed.exists() and mine.read_text() == "keep"
    store.verify()


def test_files_the_manifest_names_stay_inside_the_store_and_are_plain_files(slider_store, tmp_path):
    """The checksum detects accidents, not tampering (anyone may recompute it): paths are confined anyway."""
    root = _copy(slider_store[2], tmp_path / "s")
    payload = json.loads((root / MANIFEST).read_text())
    entry = payload["edges"]["hand/block"]["models"]["forward"]
    outside = tmp_path / "outside_model.skops"
    outside.write_bytes((root / entry["file"]).read_bytes())
    for planted in ("models/../../outside_model.skops", str(outside)):
        entry["file"] = planted
        payload["checksum"] = manifest_checksum(payload)
        (root / MANIFEST).write_text(json.dumps(payload))
        with pytest.raises(StoreError, match="lies outside the store's models/ and data/"):
            open_store(root).verify()
    fifo = root / "models" / ("ef" * 32 + ".skops")
    os.mkfifo(fifo)
    entry["file"] = f"models/{fifo.name}"
    payload["checksum"] = manifest_checksum(payload)
    (root / MANIFEST).write_text(json.dumps(payload))
    with pytest.raises(StoreError, match="model file is not a regular file"):   # not read: it would never end
        open_store(root).verify()


def test_a_models_folder_linked_elsewhere_is_refused_and_nothing_there_is_deleted(slider_store, tmp_path):
    p, seg, _ = slider_store
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    precious = elsewhere / ("12" * 32 + ".skops")
    precious.write_bytes(b"someone else's")
    root = tmp_path / "s"
    root.mkdir()
    (root / "models").symlink_to(elsewhere)
    result = learn(p, seg)
    with pytest.raises(StoreError, match="models/ leads outside the store"):
        save_store(root, result.manifest, result.blobs)
    assert precious.read_bytes() == b"someone else's"


def test_numeric_inverse_follows_its_forward_model(slider_store, tmp_path):
    p, seg, _ = slider_store
    from ichain_cli.spec import pipeline_from_dict

    def spec(forward: str):
        data = p.model_dump(by_alias=True)
        data["interactions"][0]["estimator"] = {"forward": forward, "inverse_method": "numeric"}
        return pipeline_from_dict(data, source=FIXTURES / "slider.yaml")

    first = learn(spec("polynomial"), seg)
    store = save_store(tmp_path / "s", first.manifest, first.blobs)
    models = store.manifest.edges["hand/block"].models
    assert models["inverse"].method == "numeric" and models["inverse"].file == models["forward"].file
    ts = seg.edges["hand/block"].inverse
    actions = predict(store.model(models["inverse"]), models["inverse"], ts.x[:20])
    # block moves 0.1 per unit of hand: the hand is recovered within the noise (0.01 / 0.1)
    assert np.sqrt(np.mean((actions - ts.y[:20]) ** 2)) < 0.2
    second = learn(spec("knn"), seg, previous=store.manifest, exists=lambda e: True, load=store.model)
    assert "hand/block inverse" in second.fitted
    new = second.manifest.edges["hand/block"].models
    assert new["inverse"].file == new["forward"].file != models["forward"].file


def test_params_from_the_spec(slider_store):
    p, seg, _ = slider_store
    from ichain_cli.errors import SpecError
    from ichain_cli.spec import pipeline_from_dict

    def spec(params):
        data = p.model_dump(by_alias=True)
        data["interactions"][0]["estimator"] = {"forward": "knn", "params": {"forward": params}}
        return pipeline_from_dict(data, source=FIXTURES / "slider.yaml")

    # a list joins the cross-validation grid; a single value is fixed
    result = learn(spec({"n_neighbors": [2, 4], "p": 1}), seg)
    assert result.manifest.edges["hand/block"].models["forward"].params["n_neighbors"] in (2, 4)
    with pytest.raises(SpecError, match="slider.yaml: interactions\\[0\\].estimator: knn for hand/block forward "
                                        "cannot be fitted with params \\{'weights': 'sometimes'\\}"):
        learn(spec({"weights": "sometimes"}), seg)


def test_classifier_support_is_a_plain_checked_array(tmp_path):
    p = load_pipeline("water_dispenser")
    logs = [p.resolve(p.sample_logs[0]) / f"carry_cup-00{k}.mcap" for k in (0, 1)]
    seg = segment(p, iter_episodes(logs, p))
    store = save_store(tmp_path / "s", (result := learn(p, seg)).manifest, result.blobs)
    act = store.manifest.edges["hand/cup"].models["activation"]
    ts = seg.edges["hand/cup"].activation
    support = store.support(act)
    # the samples at which the grasp did happen, in the classifier's input columns
    assert act.support.rows == int(ts.y.sum()) == len(support) and support.shape[1] == len(act.inputs)
    assert np.array_equal(np.sort(support, axis=0), np.sort(ts.x[ts.y[:, 0] > 0.5], axis=0))
    deact = store.manifest.edges["hand/cup"].models["deactivation"]
    # a deactivation classifier says True when the edge switches off: its support is where it did
    assert store.support(deact).shape[0] == int(seg.edges["hand/cup"].deactivation.y.sum()) > 0
    forward = store.manifest.edges["hand/cup"].models["forward"]  # its support: its inputs, in their order
    assert np.array_equal(store.support(forward), seg.edges["hand/cup"].forward.x)
    assert store.manifest.edges["hand/cup"].models["inverse"].support is None
    path = store.root / act.support.file
    assert path.suffix == ".npy" and np.load(path, allow_pickle=False).shape == support.shape
    data = bytearray(path.read_bytes())
    data[-1] ^= 0xFF
    path.write_bytes(bytes(data))
    with pytest.raises(StoreError, match=r"support file was changed.*") as err:
        open_store(store.root).support(act)
    assert str(path) in str(err.value)


def _learn(store, *logs):
    import subprocess
    import sys

    return subprocess.Popen([sys.executable, "-m", "ichain_cli", "learn", "car_game", *map(str, logs), "--store",
                             str(store), "--json"], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)


@pytest.mark.slow
def test_a_learn_killed_at_any_moment_leaves_the_old_store_or_the_new(tmp_path):
    """Issue #8: kill `ichain learn` midway (SIGKILL, no cleanup) at several moments; the store then loads,
    verifies, and is the one from before or the one after, never a mix."""
    import time

    logs = sorted((data_dir("sample_logs") / "car_game").glob("*.mcap"))
    store = tmp_path / "store"
    assert _learn(store, *logs[:2], logs[5]).wait() == 0
    old = open_store(store).manifest.checksum
    assert _learn(tmp_path / "new", *logs).wait() == 0
    new = open_store(tmp_path / "new").manifest.checksum
    for delay in (0.3, 2.0, 4.5):          # reading, early fits, late fits (learn takes about 10 s)
        proc = _learn(store, *logs)
        time.sleep(delay)
        proc.kill()
        proc.wait()
        st = open_store(store)
        st.verify()
        assert st.manifest.checksum in (old, new), delay
        assert _left_behind(store) == [], f"worker processes outlived ichain learn killed at {delay} s"


def _left_behind(store, patience: float = 5.0) -> list[str]:
    """The processes (forked workers) whose command line names `store`, once they had `patience` s to leave."""
    import time
    from pathlib import Path
    deadline = time.monotonic() + patience
    while True:
        found = []
        for proc in Path("/proc").glob("[0-9]*"):
            try:
                if str(store).encode() in (proc / "cmdline").read_bytes():
                    found.append(proc.name)
            except OSError:
                continue
        if not found or time.monotonic() > deadline:
            return found
        time.sleep(0.2)


@pytest.mark.slow
def test_two_learns_on_one_store_at_once_both_finish_and_it_loads(tmp_path):
    logs = sorted((data_dir("sample_logs") / "car_game").glob("*.mcap"))
    store = tmp_path / "store"
    first, second = _learn(store, *logs[:3], *logs[5:7]), _learn(store, *logs)
    assert first.wait() == 0 and second.wait() == 0, (first.stderr.read(), second.stderr.read())
    st = open_store(store)
    st.verify()
    assert len(st.manifest.edges) == 3


def test_a_store_ichain_may_not_write_is_one_line_before_any_work(tmp_path):
    """/sys refuses even root (a read-only store folder cannot be made here, where tests run as root)."""
    from typer.testing import CliRunner

    from ichain_cli.cli import app

    result = CliRunner().invoke(app, ["learn", "car_game", "--store", "/sys/ichain_store"])
    assert result.exit_code == 2 and "Traceback" not in result.output
    assert "/sys/ichain_store: cannot write the store: Operation not permitted" in result.stderr


def test_a_write_that_fails_midway_leaves_the_store_as_it_was(slider_store, tmp_path, monkeypatch):
    import errno

    import ichain_cli.store.store as store_module

    p, seg, store = slider_store
    root = _copy(store, tmp_path / "s")
    before = (root / MANIFEST).read_bytes()
    refit = learn(p, seg, previous=store.manifest, refit=True)

    def full(path, data):
        raise OSError(errno.ENOSPC, "No space left on device", str(path))
    monkeypatch.setattr(store_module, "_atomic_write", full)
    with pytest.raises(StoreError, match="cannot write .*: No space left on device.*the store is as it was"):
        save_store(root, refit.manifest, {"models/" + "0" * 64 + ".skops": b"x", **refit.blobs})
    assert (root / MANIFEST).read_bytes() == before
    open_store(root).verify()
