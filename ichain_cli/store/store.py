"""The model store: a folder with a JSON manifest and content-addressed skops model files (docs/store.md).

The only module that serialises models. Model files are skops archives loaded with an explicit
allow-list of the types ichain writes, never pickle, so loading a file cannot run its code; the
classifiers' support samples are plain `.npy` arrays, loaded with allow_pickle=False. Every
file's sha256 is in the manifest and checked on load; the manifest carries its own checksum.
Writes are atomic: model files first (each renamed into place), then the manifest, renamed over
the old one; a crash leaves the old store or the new one, plus at worst unreferenced files that
the next save removes.
"""

from __future__ import annotations

import contextlib
import fcntl
import hashlib
import io
import json
import os
import platform
import re
import stat
import zipfile
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import sklearn
import skops
import skops.io as sio
from pydantic import ValidationError

from ichain_cli import __version__
from ichain_cli.errors import StoreError
from ichain_cli.learn.estimators import fitted_problem
from ichain_cli.store.allowlist import ALLOWED_TYPES
from ichain_cli.store.manifest import FORMAT, Manifest, ModelEntry

MANIFEST = "manifest.json"
MODELS = "models"
DATA = "data"
LOCK = ".lock"


def library_versions() -> dict[str, str]:
    return {"ichain": __version__, "scikit-learn": sklearn.__version__, "numpy": np.__version__,
            "skops": skops.__version__, "python": platform.python_version()}


def _sha256(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def _atomic_write(path: Path, data: bytes) -> None:
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    with open(tmp, "wb") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def manifest_checksum(payload: dict[str, Any]) -> str:
    body = {k: v for k, v in payload.items() if k != "checksum"}
    return _sha256(json.dumps(body, sort_keys=True, separators=(",", ":")).encode())


MAX_FILE_BYTES = 1 << 30   # a model or array file larger than this is not one ichain wrote (they are MBs)


def dump_model(model: Any) -> bytes:
    """A fitted estimator as skops bytes, the same bytes for the same fitted state (`_reproducible`); refuses
    types outside the allow-list (they could not be loaded)."""
    data, signature = _reproducible(sio.dumps(model))
    untrusted = _AUDITS.get(signature)
    if untrusted is None:
        untrusted = _AUDITS[signature] = frozenset(sio.get_untrusted_types(data=data))
    foreign = untrusted - ALLOWED_TYPES
    if foreign:
        raise StoreError(f"estimator holds types outside ichain's allow-list: {sorted(foreign)}")
    return data


# The types skops would not trust in a schema, by the schema's type signature (`_reproducible`): the audit builds
# skops' whole node tree (0.12 s for a boosted forest of 600 trees), and its answer depends only on the types the
# nodes name, so the models of one kind are audited once per process.
_AUDITS: dict[frozenset[str], frozenset[str]] = {}

# skops node kinds whose distrust is that of the type the node names (and its children's); a node of any other
# kind (a function, a method, a partial) enters the signature whole, so that nothing it refers to is taken as read
_TYPED_NODES = frozenset({"ObjectNode", "NdArrayNode", "JsonNode", "ListNode", "DictNode", "TupleNode", "TypeNode",
                          "SliceNode", "RandomGeneratorNode", "RandomStateNode", "LossNode"})


_FIXED_TIME = (1980, 1, 1, 0, 0, 0)   # the earliest a zip entry can say


def _reproducible(data: bytes) -> tuple[bytes, frozenset[str]]:
    """skops bytes that depend only on the model, and the schema's type signature (every node kind and type it
    names). skops names each node by `id()` of its object (a memory address, "__id__" in schema.json and each
    array's member name "<id>.npy") and stamps every zip entry with the time of writing, so the same fit gave
    other bytes (and another content address) each run. Here ids are renumbered 1, 2, ... in the order
    schema.json meets them — the same identities, so shared objects stay shared on loading — and entries are
    written in name order with a fixed time."""
    with zipfile.ZipFile(io.BytesIO(data)) as z:
        members = {info.filename: (z.read(info), info.compress_type) for info in z.infolist()}
    text, schema_compression = members.pop("schema.json")
    tree = json.loads(text)
    order: dict[int, int] = {}
    signature: set[str] = set()

    def renumber(node: Any) -> Any:
        if isinstance(node, dict):
            loader = node.get("__loader__")
            if loader is not None:
                signature.add(f"{loader} {node.get('__module__')}.{node.get('__class__')}" if loader in _TYPED_NODES
                              else json.dumps(node, sort_keys=True))
            out = {}
            for key, value in node.items():
                if key == "__id__" and isinstance(value, int):
                    value = order.setdefault(value, len(order) + 1)
                elif key == "file" and isinstance(value, str) and value.endswith(".npy") and value[:-4].isdigit():
                    value = f"{order.setdefault(int(value[:-4]), len(order) + 1)}.npy"
                out[key] = renumber(value)
            return out
        return [renumber(v) for v in node] if isinstance(node, list) else node

    # compact: the indented form skops writes is for people, and took 10x as long to encode (0.37 of
    # 0.41 s for the dispenser's 34 models)
    schema = json.dumps(renumber(tree), separators=(",", ":")).encode()
    renamed = {(f"{order[int(name[:-4])]}.npy" if name[:-4].isdigit() and int(name[:-4]) in order else name): m
               for name, m in members.items()}
    out = io.BytesIO()
    with zipfile.ZipFile(out, "w") as z:
        for name, (body, compression) in sorted(renamed.items()) + [("schema.json", (schema, schema_compression))]:
            info = zipfile.ZipInfo(name, date_time=_FIXED_TIME)
            info.compress_type, info.create_system, info.external_attr = compression, 3, 0o644 << 16
            z.writestr(info, body)
    return out.getvalue(), frozenset(signature)


def load_model(data: bytes, shown: str) -> Any:
    """Load skops bytes trusting only the allow-list: any other type is refused, naming the file."""
    try:
        with zipfile.ZipFile(io.BytesIO(data)) as z:
            unpacked = sum(info.file_size for info in z.infolist())
    except (zipfile.BadZipFile, ValueError, OSError) as err:
        raise StoreError(f"not a readable model file ({type(err).__name__}: {err})", file=shown) from err
    if unpacked > MAX_FILE_BYTES:   # a zip bomb: skops would unpack every member into memory
        raise StoreError(f"model file unpacks to {unpacked / 2**30:,.1f} GiB (at most {MAX_FILE_BYTES / 2**30:.0f} GiB; "
                         f"{len(data) / 2**20:,.1f} MiB packed)", file=shown,
                         hint="ichain's model files unpack to MBs; relearn the store with ichain learn")
    try:
        untrusted = set(sio.get_untrusted_types(data=data))
    except Exception as err:  # a damaged archive fails in zipfile or json
        raise StoreError(f"not a readable model file ({type(err).__name__}: {err})", file=shown) from err
    foreign = untrusted - ALLOWED_TYPES
    if foreign:
        raise StoreError(f"model file holds types ichain does not write: {sorted(foreign)[:3]}", file=shown,
                         hint="refusing to load it; relearn the store with ichain learn")
    try:
        return sio.loads(data, trusted=sorted(untrusted))
    except Exception as err:
        raise StoreError(f"cannot load model ({type(err).__name__}: {err})", file=shown) from err


OWN_FILE = re.compile(r"\.?[0-9a-f]{64}\.(skops|npy)(\.\d+\.tmp)?")   # what save_store writes (and its temporaries)


def _inside(root: Path, path: Path) -> bool:
    """Whether `path`, symlinks resolved, lies in the store's own models/ or data/ folder."""
    real = path.resolve()
    return any(real.is_relative_to((root / folder).resolve()) and (root / folder).resolve().is_relative_to(root.resolve())
               for folder in (MODELS, DATA))


def read_store_file(root: Path, relative: str, what: str) -> bytes:
    """The bytes of a file the manifest names, read only if it is a regular file inside the store's models/
    or data/ (no absolute path, no `..`, no symlink out: a manifest's checksum can be recomputed by anyone
    who edits it) and no larger than MAX_FILE_BYTES (a FIFO or /dev/zero would be read without end)."""
    path = root / relative
    if not _inside(root, path):
        raise StoreError(f"{what} file {relative!r} lies outside the store's {MODELS}/ and {DATA}/", file=str(root),
                         hint="the manifest was edited; relearn with ichain learn --refit")
    try:
        info = path.stat()
        if not stat.S_ISREG(info.st_mode):
            raise StoreError(f"{what} file is not a regular file", file=str(path))
        if info.st_size > MAX_FILE_BYTES:
            raise StoreError(f"{what} file is {info.st_size:,} bytes, more than any ichain writes", file=str(path))
        return path.read_bytes()
    except OSError as err:
        raise StoreError(f"{what} file missing or unreadable: {err.strerror}", file=str(path)) from err


class Store:
    """An opened model store: the manifest, and models loaded (and verified) on first use."""

    def __init__(self, root: Path, manifest: Manifest) -> None:
        self.root = root
        self.manifest = manifest
        self._models: dict[str, Any] = {}

    def model(self, entry: ModelEntry) -> Any:
        if entry.file not in self._models:
            path = self.root / entry.file
            data = read_store_file(self.root, entry.file, "model")
            if _sha256(data) != entry.sha256:
                raise StoreError("model file was changed since it was written (sha256 mismatch)", file=str(path),
                                 hint="the store is damaged or edited; relearn with ichain learn --refit")
            model = load_model(data, str(path))
            problem = fitted_problem(model, entry.estimator, entry.role in ("activation", "deactivation"),
                                     len(entry.inputs), len(entry.outputs))
            if problem is not None:
                raise StoreError(f"the {entry.role} model {problem}", file=str(path),
                                 hint="the store is damaged or edited; relearn with ichain learn --refit")
            self._models[entry.file] = model
        return self._models[entry.file]

    def support(self, entry: ModelEntry) -> np.ndarray | None:
        """A classifier's support samples (see ModelEntry.support), checked against their sha256."""
        if entry.support is None:
            return None
        path = self.root / entry.support.file
        data = read_store_file(self.root, entry.support.file, "support")
        if _sha256(data) != entry.support.sha256:
            raise StoreError("support file was changed since it was written (sha256 mismatch)", file=str(path),
                             hint="the store is damaged or edited; relearn with ichain learn --refit")
        return load_array(data, str(path))

    def has(self, entry: ModelEntry) -> bool:
        """Whether every file of the entry is still in the store (so it can be reused)."""
        return all((self.root / f).is_file() for f in entry.files())

    def verify(self, progress: Callable[[], None] | None = None) -> None:
        """Load every model and array: raises StoreError on the first damaged or untrusted file; `progress()`
        after each model."""
        for entry in self.manifest.entries():
            self.model(entry)
            self.support(entry)
            if progress is not None:
                progress()


def open_store(root: str | Path, pipeline: str | None = None, *, hint: str | None = None) -> Store:
    """Open a store, checking the manifest's format and checksum (and, given `pipeline`, that it is that
    pipeline's store); models are checked as they load."""
    st = _open(Path(root))
    if pipeline is not None and st.manifest.pipeline != pipeline:
        raise StoreError(f"store holds pipeline '{st.manifest.pipeline}', not '{pipeline}'", file=str(root),
                         hint=hint)
    return st


def _open(root: Path) -> Store:
    path = root / MANIFEST
    if not path.is_file():
        raise StoreError("no model store here (no manifest.json)", file=str(root),
                         hint="create one with: ichain learn PIPELINE --store DIR")
    try:
        payload = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise StoreError(f"manifest is not readable JSON ({err})", file=str(path)) from err
    if not isinstance(payload, dict) or payload.get("format") != FORMAT:
        raise StoreError(f"not an {FORMAT} manifest", file=str(path))
    if payload.get("checksum") != manifest_checksum(payload):
        raise StoreError("manifest was changed since it was written (checksum mismatch)", file=str(path),
                         hint="the store is damaged or edited; relearn with ichain learn --refit")
    try:
        manifest = Manifest.model_validate(payload)
    except ValidationError as err:
        raise StoreError(f"manifest does not match the store schema: {err.errors()[0]['msg']}", file=str(path)) from err
    return Store(root, manifest)


def dump_array(array: np.ndarray) -> bytes:
    buffer = io.BytesIO()
    np.save(buffer, np.asarray(array, dtype=np.float64), allow_pickle=False)
    return buffer.getvalue()


def load_array(data: bytes, shown: str) -> np.ndarray:
    try:
        return np.load(io.BytesIO(data), allow_pickle=False)
    except (ValueError, OSError, EOFError) as err:
        raise StoreError(f"not a plain numpy array ({err})", file=shown) from err


def blob_path(digest: str, kind: str) -> str:
    """Where a content-addressed file lives in the store: models/<sha256>.skops or data/<sha256>.npy."""
    return f"{MODELS}/{digest}.skops" if kind == "model" else f"{DATA}/{digest}.npy"


@contextlib.contextmanager
def store_lock(root: str | Path, on_wait: Callable[[], None] | None = None) -> Iterator[None]:
    """Hold the store for one writer: a second `ichain learn` on the same store waits for the first (its
    cleanup of unreferenced files would otherwise delete what the other just wrote). An advisory lock
    on STORE/.lock, released by the OS if the holder dies. A store folder this call created is removed
    again when what it holds fails with nothing but the lock in it (a failed first learn leaves no folder)."""
    root = Path(root)
    created = not root.exists()
    try:
        root.mkdir(parents=True, exist_ok=True)
        f = open(root / LOCK, "a+b")
    except OSError as err:   # a read-only store, a folder of someone else's, /proc
        raise StoreError(f"cannot write the store: {err.strerror or err}", file=str(root),
                         hint="a store is a folder ichain may write; give another --store") from err
    with f:
        try:
            fcntl.flock(f.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            if on_wait is not None:
                on_wait()
            fcntl.flock(f.fileno(), fcntl.LOCK_EX)
        try:
            yield
        except BaseException:
            if created and [x.name for x in root.iterdir()] == [LOCK]:
                (root / LOCK).unlink()
                root.rmdir()
            raise
        finally:
            fcntl.flock(f.fileno(), fcntl.LOCK_UN)


def save_store(root: str | Path, manifest: Manifest, blobs: dict[str, bytes]) -> Store:
    """Write the files (`blobs`: path in the store -> bytes, content-addressed) then the manifest, atomically;
    drop unreferenced files."""
    root = Path(root)
    for folder in (MODELS, DATA):
        try:
            (root / folder).mkdir(parents=True, exist_ok=True)
        except OSError as err:
            raise StoreError(f"cannot write the store: {err.strerror or err}", file=str(root / folder),
                             hint="a store is a folder ichain may write; give another --store") from err
        if not (root / folder).resolve().is_relative_to(root.resolve()):
            raise StoreError(f"{folder}/ leads outside the store (a symlink to {(root / folder).resolve()})",
                             file=str(root), hint="the store writes and deletes only its own files; "
                                                  "make it a plain folder")
    payload = manifest.model_dump(mode="json", by_alias=True)
    payload["checksum"] = manifest_checksum(payload)
    try:
        for rel, data in blobs.items():
            target = root / rel
            if not target.exists() or _sha256(target.read_bytes()) != _sha256(data):
                _atomic_write(target, data)
        _atomic_write(root / MANIFEST, (json.dumps(payload, indent=2) + "\n").encode())
    except OSError as err:   # a full disk, a file made read-only: the old manifest (if any) still stands
        raise StoreError(f"cannot write {err.filename or 'the store'}: {err.strerror or err}", file=str(root),
                         hint="the store is as it was before this learn; free space or fix permissions, "
                              "then learn again") from err
    referenced = {f for e in manifest.entries() for f in e.files()}
    for folder in (MODELS, DATA):
        for stale in (root / folder).iterdir():
            # only what the store writes: content-addressed files; a file of another name is not its to delete
            if f"{folder}/{stale.name}" not in referenced and stale.is_file() and not stale.is_symlink() \
                    and OWN_FILE.fullmatch(stale.name):
                with contextlib.suppress(OSError):   # one left behind is garbage, not damage: nothing names it
                    stale.unlink(missing_ok=True)
    return Store(root, Manifest.model_validate(payload))
