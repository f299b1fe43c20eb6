"""``manipred import features DIR --labels labels.csv --out ROOT``: precomputed T × D features from ``.npy``,
``.npz`` (``index``: the key) or ``.mat`` files (v5 via scipy, v7.3 via h5py; ``index``: the position in a cell
or struct array, in MATLAB's column-major order, or a field of a scalar struct). Each array is checked (2-D,
T ≥ 2, real, finite, one D for all) and written as float32 ``.npy`` under ``ROOT/features/`` (docs/DATA.md).
"""
from __future__ import annotations

from pathlib import Path

import h5py
import numpy as np

from manipred.data.manifest import COLUMNS
from manipred.core.errors import ConfigError, DataError
from manipred.data.importers.common import (declared_actions, finish, parser, read_labels, refuse_or_report,
                                            safe_name, staged)
from manipred.core.io import save_npy

KINDS = {"file": "unreadable file", "array": "bad array", "labels": "bad labels row", "duplicate": "duplicate id"}


class MatFile:
    """The sequences of one .mat file (v5 or v7.3), by index (int) or field name (str)."""

    def __init__(self, path: Path, variable: str | None, field: str | None) -> None:
        self.path, self.field = path, field
        self.h5 = h5py.is_hdf5(str(path))
        self.items = self._load_h5(variable) if self.h5 else self._load_v5(variable)

    def _pick(self, names: list[str], variable: str | None) -> str:
        if variable is not None:
            if variable not in names:
                raise DataError(f"{self.path}: no variable {variable!r} (variables: {', '.join(names) or 'none'})")
            return variable
        if len(names) != 1:
            raise DataError(f"{self.path}: holds variables {', '.join(names)}; choose one with --variable")
        return names[0]

    def _load_v5(self, variable: str | None) -> dict:
        import scipy.io

        try:
            data = scipy.io.loadmat(str(self.path), squeeze_me=False, struct_as_record=True)
        except (ValueError, OSError, NotImplementedError, TypeError) as e:
            raise DataError(f"{self.path}: not a readable .mat file ({e})") from None
        name = self._pick(sorted(k for k in data if not k.startswith("__")), variable)
        v = data[name]
        where = f"{self.path} variable {name}"
        if v.dtype.names:  # struct (array)
            if self.field is not None:
                if self.field not in v.dtype.names:
                    raise DataError(f"{where}: no field {self.field!r} (fields: {', '.join(v.dtype.names)})")
                return {i: e[self.field] for i, e in enumerate(v.ravel(order="F"))}
            if v.size != 1:
                raise DataError(f"{where}: a {v.size}-element struct array; name the field holding the "
                                f"matrices with --field (fields: {', '.join(v.dtype.names)})")
            return {f: v[f].ravel()[0] for f in v.dtype.names}
        if v.dtype == object:  # cell array
            return dict(enumerate(v.ravel(order="F")))
        return {0: v}

    def _load_h5(self, variable: str | None) -> dict:
        try:
            f = h5py.File(str(self.path), "r")
        except OSError as e:
            raise DataError(f"{self.path}: not a readable .mat v7.3 file ({e})") from None
        with f:
            name = self._pick(sorted(k for k in f.keys() if not k.startswith("#")), variable)
            v = f[name]
            where = f"{self.path} variable {name}"

            def mat(obj) -> np.ndarray:
                if not isinstance(obj, h5py.Dataset):
                    raise DataError(f"{where}: expected a numeric matrix, found a {type(obj).__name__}")
                a = obj[()]
                return a.T if getattr(a, "ndim", 0) >= 2 else np.asarray(a)  # MATLAB writes column-major

            def refs(ds) -> list:
                return [mat(f[r]) for r in ds[()].ravel()]

            if isinstance(v, h5py.Group):  # struct
                fields = sorted(v.keys())
                if self.field is not None:
                    if self.field not in v:
                        raise DataError(f"{where}: no field {self.field!r} (fields: {', '.join(fields)})")
                    ds = v[self.field]
                    return dict(enumerate(refs(ds))) if ds.dtype == h5py.ref_dtype else {0: mat(ds)}
                if any(v[k].dtype == h5py.ref_dtype for k in fields if isinstance(v[k], h5py.Dataset)):
                    raise DataError(f"{where}: a struct array; name the field holding the matrices with --field "
                                    f"(fields: {', '.join(fields)})")
                return {k: mat(v[k]) for k in fields}
            if v.dtype == h5py.ref_dtype:  # cell array
                return dict(enumerate(refs(v)))
            return {0: mat(v)}

    def get(self, index: str) -> tuple[np.ndarray, str]:
        keys = list(self.items)
        if index == "":
            if len(keys) != 1:
                raise DataError(f"{self.path}: holds {len(keys)} sequences; give each labels row an index "
                                f"({_keys_text(keys)})")
            return self.items[keys[0]], f"{self.path}"
        key: int | str = int(index) if index.lstrip("-").isdigit() and isinstance(keys[0], int) else index
        if key not in self.items:
            raise DataError(f"{self.path}: no sequence at index {index!r} ({_keys_text(keys)})")
        return self.items[key], f"{self.path} index {index}"


def _keys_text(keys: list) -> str:
    return f"indices 0..{len(keys) - 1}" if keys and isinstance(keys[0], int) else "fields " + ", ".join(map(str, keys))


def check_array(a, where: str, dim: int | None) -> np.ndarray:
    """T × D real finite float32, or a one-line ``DataError`` naming ``where``."""
    a = np.asarray(a)
    if a.dtype == object or a.dtype.kind not in "biuf":
        raise DataError(f"{where}: dtype {a.dtype} is not real numeric (expected a T×D number matrix)")
    if a.ndim != 2:
        raise DataError(f"{where}: shape {a.shape}, expected 2-D T×D (frames × feature dimensions)")
    if a.shape[0] < 2 or a.shape[1] < 1:
        raise DataError(f"{where}: shape {a.shape}, expected T×D with T >= 2 frames (a row vector? store it "
                        f"as a column, T×1)")
    bad = ~np.isfinite(a)
    if bad.any():
        t = int(np.argwhere(bad)[0, 0])
        raise DataError(f"{where}: NaN or inf at frame {t} ({int(bad.any(1).sum())} of {a.shape[0]} frames)")
    if dim is not None and a.shape[1] != dim:
        raise DataError(f"{where}: {a.shape[1]} feature dimensions, earlier sequences have {dim}")
    return a.astype(np.float32)


class Sources:
    """Opens each feature file once."""

    def __init__(self, folder: Path, variable: str | None, field: str | None) -> None:
        self.folder, self.variable, self.field, self.open = folder, variable, field, {}

    def get(self, rel: str, index: str) -> tuple[np.ndarray, str]:
        path = self.folder / rel
        if path not in self.open:
            self.open[path] = self._load(path)
        src = self.open[path]
        if isinstance(src, MatFile):
            return src.get(index)
        if isinstance(src, np.ndarray):
            if index:
                raise DataError(f"{path}: a .npy holds one array; index {index!r} given")
            return src, str(path)
        keys = list(src)
        if not index:
            if len(keys) != 1:
                raise DataError(f"{path}: holds arrays {', '.join(keys)}; give each labels row an index (the key)")
            index = keys[0]
        if index not in src:
            raise DataError(f"{path}: no array {index!r} (keys: {', '.join(keys)})")
        return src[index], f"{path} key {index}"

    def _load(self, path: Path):
        if not path.is_file():
            raise DataError(f"{path}: file does not exist")
        ext = path.suffix.lower()
        try:
            if ext == ".npy":
                return np.load(path, allow_pickle=False)
            if ext == ".npz":
                with np.load(path, allow_pickle=False) as z:
                    return {k: z[k] for k in z.files}
        except (ValueError, OSError, EOFError) as e:
            raise DataError(f"{path}: not a readable {ext} file ({e})") from None
        if ext == ".mat":
            return MatFile(path, self.variable, self.field)
        raise DataError(f"{path}: unsupported file type {ext!r} (expected .npy, .npz or .mat)")


def import_features(folder: str | Path, labels: str | Path, out: str | Path, variable: str | None = None,
                    field: str | None = None, skip_bad: bool = False, force: bool = False,
                    name: str | None = None) -> dict:
    folder, labels, out = Path(folder), Path(labels), Path(out)
    if not folder.is_dir():
        raise DataError(f"{folder}: not a folder")
    table = _read_labels(labels)
    src = Sources(folder, variable, field)
    bad: list[tuple[str, str]] = []
    rows, arrays, seen, dim = [], {}, {}, None
    for i, r in enumerate(table, start=1):
        rel, index = r.pop("file"), r.pop("index", "")
        missing = [k for k in ("file", "object", "action") if not (rel if k == "file" else r.get(k))]
        if missing:
            bad.append(("labels", f"{labels} row {i}: empty {', '.join(missing)}"))
            continue
        sid = r.pop("seq_id", "") or safe_name(f"{Path(rel).with_suffix('').as_posix().replace('/', '_')}"
                                               f"{'_' + index if index else ''}")
        if sid in seen:
            bad.append(("duplicate", f"{labels} row {i}: duplicate id {sid!r} (also row {seen[sid]})"))
            continue
        try:
            raw, where = src.get(rel, index)
        except DataError as e:
            bad.append(("file", f"{labels} row {i}: {e}"))
            continue
        try:
            x = check_array(raw, where, dim)
        except DataError as e:
            bad.append(("array", str(e)))
            continue
        if r.get("n_frames") and r["n_frames"] != str(x.shape[0]):
            bad.append(("labels", f"{where}: labels row {i} gives n_frames={r['n_frames']}, the array has "
                                  f"{x.shape[0]} frames"))
            continue
        dim = x.shape[1] if dim is None else dim
        seen[sid] = i
        arrays[sid] = x
        rows.append({**r, "seq_id": sid, "subject": r.get("subject") or "unknown", "n_frames": x.shape[0],
                     "touch_frame": r.get("touch_frame", ""), "features": f"features/{sid}.npy"})
    summary = refuse_or_report(bad, KINDS, len(rows), skip_bad)
    with staged(out, force) as tmp:
        for sid, x in arrays.items():
            save_npy(tmp / "features" / f"{sid}.npy", x)
        info = {"name": name or folder.resolve().name, "actions": declared_actions(rows),
                "source": {"format": "features", "folder": str(folder.resolve()), "labels": str(labels)}}
        finish(tmp, info, rows, out)
    print(f"wrote {out}: {len(rows)} feature sequences ({dim} dimensions), {len(info['actions'])} object(s), "
          f"{sum(len(v) for v in info['actions'].values())} class(es); skipped {len(bad)}"
          f"{' (' + summary + ')' if summary else ''}")
    return {"imported": len(rows), "skipped": len(bad), "dim": dim}


def _read_labels(labels: Path) -> list[dict]:
    header, table = read_labels(labels)
    if "file" not in header:
        raise DataError(f"{labels}: needs a 'file' column (feature file relative to the folder)")
    unknown = [h for h in header if h not in (*COLUMNS, "file", "index")]
    if unknown:
        raise DataError(f"{labels}: unknown column(s) {', '.join(unknown)} (known: file, index, "
                        f"{', '.join(c for c in COLUMNS if c != 'features')})")
    if not table:
        raise DataError(f"{labels}: no rows")
    return table


def main(argv: list[str]) -> int:
    p = parser("features", "Import precomputed T×D features (.npy, .npz, .mat v5/v7.3) with a labels CSV.", "rows")
    p.add_argument("folder", help="folder holding the feature files")
    p.add_argument("--labels", required=True, help="CSV: file, [index], manifest columns (object, action, ...)")
    p.add_argument("--variable", default=None, help=".mat: the variable holding the sequences")
    p.add_argument("--field", default=None, help=".mat: the struct-array field holding each sequence's matrix")
    a = p.parse_args(argv)
    if a.field is not None and not a.field:
        raise ConfigError("--field: empty")
    import_features(a.folder, a.labels, a.out, a.variable, a.field, a.skip_bad, a.force, a.name)
    return 0
