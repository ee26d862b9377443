"""``doppler diff A B``: compare two artifacts of the same kind by content.

Content is compared by content hash, attrs, array names/shapes/dtypes and a numeric summary of
differing arrays. Provenance differences (time, argv, paths, commit) are listed with ``~`` but
do not make the artifacts different. Line prefixes: ``=`` same, ``!`` differs, ``-`` only in A,
``+`` only in B, ``~`` listed but not counted.
"""

from __future__ import annotations

import difflib
import hashlib
import json
import os
import re
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from doppler_cli.errors import InputError

from .dataset import BOOKKEEPING_ATTRS, is_dataset_path, open_dataset
from .hashing import PREFIX, hash_array_into, json_content_hash
from .jsonl import is_provenance_record, read_jsonl
from .jsonutil import canonical_json, to_jsonable, values_equal

CLOSURE_SCHEMA = "doppler.closure/1"
KINDS = ("dataset", "closure", "json", "tasks", "checkpoint", "jsonl")
MAX_LINES = 200  # per comparison; the rest is summarized as "... N more"


@dataclass
class DiffResult:
    """Outcome of a comparison: ``equal`` is what the exit code reports (0 equal, 1 differs)."""

    equal: bool
    lines: list[str]
    kind: str


@dataclass
class _Out:
    """Collects output lines; counts differences; caps the listing."""

    limit: int = MAX_LINES
    lines: list[str] = field(default_factory=list)
    differences: int = 0
    dropped: int = 0

    def _add(self, line: str) -> None:
        if len(self.lines) < self.limit:
            self.lines.append(line)
        else:
            self.dropped += 1

    def same(self, text: str) -> None:
        self._add(f"= {text}")

    def differ(self, text: str, prefix: str = "!") -> None:
        self.differences += 1
        self._add(f"{prefix} {text}")

    def note(self, text: str) -> None:
        self._add(f"~ {text}")

    def result(self, kind: str) -> DiffResult:
        lines = list(self.lines)
        if self.dropped:
            lines.append(f"... {self.dropped} more lines")
        return DiffResult(equal=self.differences == 0, lines=lines, kind=kind)


# -- formatting helpers -----------------------------------------------------------------------
def _short(value: Any, width: int = 60) -> str:
    text = json.dumps(to_jsonable(value), ensure_ascii=False, sort_keys=True)
    return text if len(text) <= width else text[: width - 3] + "..."


def _num(x: float) -> str:
    return f"{x:.6g}"


def _join(path: str, key: Any) -> str:
    if isinstance(key, int):
        return f"{path}[{key}]"
    return f"{path}.{key}" if path else str(key)


def _dtype_text(arr: np.ndarray) -> str:
    return "str" if arr.dtype.kind in "US" else str(arr.dtype)


def array_summary(a: np.ndarray, b: np.ndarray) -> str | None:
    """None when equal (NaN == NaN), else ``N of M elements differ, max |Δ| x at [i], ...``."""
    if a.shape != b.shape:
        return f"shape {a.shape} != {b.shape}"
    if a.dtype.kind in "USO" or b.dtype.kind in "USO":
        neq = np.asarray(a.astype(str) != b.astype(str))
        if not neq.any():
            return None
        first = [int(i) for i in np.unravel_index(int(np.argmax(neq)), a.shape)] if a.shape else []
        return f"{int(neq.sum())} of {a.size} elements differ, first at {first}"
    af = a.astype(np.float64)
    bf = b.astype(np.float64)
    neq = ~((af == bf) | (np.isnan(af) & np.isnan(bf)))
    if not neq.any():
        return None
    one_nan = neq & (np.isnan(af) | np.isnan(bf))  # NaN on one side only: no finite |Δ|
    with np.errstate(invalid="ignore"):
        delta = np.where(neq & ~one_nan, np.abs(af - bf), 0.0)

    def index(flat: int) -> list[int]:
        return [int(i) for i in np.unravel_index(flat, a.shape)] if a.shape else []

    first = index(int(np.argmax(neq)))
    text = f"{int(neq.sum())} of {a.size} elements differ"
    if (neq & ~one_nan).any():
        flat_max = int(np.argmax(delta))
        text += f", max |Δ| {_num(float(delta.flat[flat_max]))} at {index(flat_max)}"
        if first != index(flat_max):
            text += f", first at {first}"
    else:
        text += f", first at {first}"
    if one_nan.any():
        text += f", {int(one_nan.sum())} NaN on one side only"
    return text


def _numeric_list(value: Any) -> np.ndarray | None:
    """A list of numbers (possibly nested, rectangular) as a float array, else None."""
    if not isinstance(value, list) or not value:
        return None
    try:
        arr = np.asarray(value)
    except (ValueError, TypeError):
        return None
    if arr.dtype.kind not in "iuf" or arr.dtype == object:
        return None
    return arr


def json_diff(a: Any, b: Any, path: str, out: _Out, *, counted: bool = True) -> None:
    """Report the differences between two JSON values into ``out`` (``~`` if not counted)."""

    def report(text: str, prefix: str = "!") -> None:
        if counted:
            out.differ(text, prefix)
        else:
            out.note(text)

    label = path or "(root)"
    if isinstance(a, Mapping) and isinstance(b, Mapping):
        for key in sorted(set(a) | set(b), key=str):
            sub = _join(path, key)
            if key not in b:
                report(f"{sub} only in A", "-" if counted else "~")
            elif key not in a:
                report(f"{sub} only in B", "+" if counted else "~")
            else:
                json_diff(a[key], b[key], sub, out, counted=counted)
        return
    if isinstance(a, list) and isinstance(b, list):
        na, nb = _numeric_list(a), _numeric_list(b)
        if na is not None and nb is not None and na.shape == nb.shape:
            summary = array_summary(na, nb)
            if summary is not None:
                report(f"{label}: {summary}")
            return
        if len(a) != len(b):
            report(f"{label}: length {len(a)} {'!=' if counted else '->'} {len(b)}")
        for i, (x, y) in enumerate(zip(a, b, strict=False)):
            json_diff(x, y, _join(path, i), out, counted=counted)
        return
    if not values_equal(a, b):
        arrow = "!=" if counted else "->"
        report(f"{label}: {_short(a)} {arrow} {_short(b)}")


# -- kind detection ---------------------------------------------------------------------------
def _sniff_json(path: Path) -> Any:
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise InputError(f"not valid JSON ({exc})", path=str(path)) from None


def detect_kind(path: str | os.PathLike[str]) -> str:
    """The artifact kind of ``path``: one of :data:`KINDS` (by suffix, then content)."""
    if str(path) == "-":
        return "jsonl"
    p = Path(path)
    if not os.path.lexists(p):
        raise InputError("no such file or directory", path=str(p))
    if is_dataset_path(p):
        return "dataset"
    name = p.name.lower()
    if p.is_dir():
        raise InputError("a directory that is not a dataset cannot be compared", path=str(p))
    if name.endswith((".pt", ".pth")):
        return "checkpoint"
    if name.endswith((".jsonl", ".ndjson")):
        return "jsonl"
    if name.endswith(".json"):
        obj = _sniff_json(p)
        is_closure = isinstance(obj, dict) and obj.get("schema") == CLOSURE_SCHEMA
        return "closure" if is_closure else "json"
    with open(p, "rb") as f:
        head = f.read(4096)
    if head.startswith(b"PK\x03\x04"):  # torch.save writes a zip archive
        return "checkpoint"
    if b"\0" in head:
        raise InputError("binary file of unknown kind", path=str(p))
    text = head.decode("utf-8", errors="replace").lstrip()
    if text.startswith("{"):
        first = text.splitlines()[0] if text else ""
        try:
            json.loads(first)
            return "jsonl"
        except json.JSONDecodeError:
            obj = _sniff_json(p)
            if isinstance(obj, dict) and obj.get("schema") == CLOSURE_SCHEMA:
                return "closure"
            return "json"
    return "tasks"


# -- datasets ---------------------------------------------------------------------------------
def _diff_datasets(a: Path, b: Path) -> DiffResult:
    out = _Out()
    with open_dataset(a) as da, open_dataset(b) as db:
        ha, hb = da.content_hash(), db.content_hash()
        if ha == hb:
            out.same(f"content_hash {ha}")
        else:
            out.differ(f"content_hash: A {ha}, B {hb}")
        for label, ds, actual in (("A", da, ha), ("B", db, hb)):
            stored = ds.stored_content_hash
            if stored is not None and stored != actual:
                out.note(f"{label}: stored content_hash {stored} is stale (edited by hand?)")
        attrs_a = {k: v for k, v in da.attrs.items() if k not in BOOKKEEPING_ATTRS}
        attrs_b = {k: v for k, v in db.attrs.items() if k not in BOOKKEEPING_ATTRS}
        before = out.differences
        json_diff(attrs_a, attrs_b, "attrs", out)
        if out.differences == before:
            out.same(f"attrs ({len(attrs_a)} keys)")
        json_diff(da.attrs.get("provenance"), db.attrs.get("provenance"), "provenance", out,
                  counted=False)
        for name in sorted(set(da.arrays) | set(db.arrays)):
            if name not in db:
                out.differ(f"{name} only in A", "-")
                continue
            if name not in da:
                out.differ(f"{name} only in B", "+")
                continue
            sa, sb = da.shape(name), db.shape(name)
            ta = "str" if da.is_text(name) else str(da.dtype(name))
            tb = "str" if db.is_text(name) else str(db.dtype(name))
            if sa != sb or ta != tb:
                out.differ(f"{name}: A {sa} {ta}, B {sb} {tb}")
                continue
            summary = None if ha == hb else array_summary(da[name], db[name])
            if summary is None:
                out.same(f"{name} {sa} {ta}")
            else:
                out.differ(f"{name}: {summary}")
    return out.result("dataset")


# -- JSON documents (closures, summaries) -----------------------------------------------------
def _diff_json(a: Path, b: Path, kind: str) -> DiffResult:
    out = _Out()
    oa, ob = _sniff_json(a), _sniff_json(b)
    exclude = ("provenance", "content_hash")
    ha, hb = json_content_hash(oa, exclude), json_content_hash(ob, exclude)
    if ha == hb:
        out.same(f"content_hash {ha}")
    else:
        out.differ(f"content_hash: A {ha}, B {hb}")
    if isinstance(oa, dict) and isinstance(ob, dict):
        json_diff({k: v for k, v in oa.items() if k not in exclude},
                  {k: v for k, v in ob.items() if k not in exclude}, "", out)
        json_diff(oa.get("provenance"), ob.get("provenance"), "provenance", out, counted=False)
    else:
        json_diff(oa, ob, "", out)
    return out.result(kind)


# -- task files -------------------------------------------------------------------------------
def task_lines(text: str) -> list[tuple[int, str]]:
    """``(line_no, formula)`` of a task file: ``#`` comments and blank lines dropped,
    whitespace runs collapsed (the formula text otherwise as written)."""
    out = []
    for no, raw in enumerate(text.splitlines(), start=1):
        line = re.sub(r"\s+", " ", raw.split("#", 1)[0]).strip()
        if line:
            out.append((no, line))
    return out


def _read_text(path: Path) -> str:
    try:
        return path.read_text(encoding="utf-8")
    except UnicodeDecodeError as exc:
        raise InputError(f"not UTF-8 text ({exc.reason})", path=str(path)) from None


def _diff_tasks(a: Path, b: Path) -> DiffResult:
    out = _Out()
    la, lb = task_lines(_read_text(a)), task_lines(_read_text(b))
    fa, fb = [f for _, f in la], [f for _, f in lb]

    def digest(formulas: list[str]) -> str:
        return PREFIX + hashlib.sha256("\n".join(formulas).encode("utf-8")).hexdigest()

    if fa == fb:
        out.same(f"{len(fa)} formulas, content_hash {digest(fa)}")
        return out.result("tasks")
    out.differ(f"content_hash: A {digest(fa)}, B {digest(fb)} ({len(fa)} vs {len(fb)} formulas)")
    matcher = difflib.SequenceMatcher(a=fa, b=fb, autojunk=False)
    for op, i1, i2, j1, j2 in matcher.get_opcodes():
        if op == "equal":
            continue
        for i in range(i1, i2):
            out.differ(f"A:{la[i][0]}: {fa[i]}", "-")
        for j in range(j1, j2):
            out.differ(f"B:{lb[j][0]}: {fb[j]}", "+")
    return out.result("tasks")


# -- JSON-lines streams -----------------------------------------------------------------------
def _diff_jsonl(a: str | Path, b: str | Path) -> DiffResult:
    out = _Out()

    def load(p: str | Path) -> tuple[list[tuple[int, dict]], list[dict]]:
        records, headers = [], []
        for no, rec in read_jsonl(p):
            (headers if is_provenance_record(rec) else records).append((no, rec))
        return records, [h for _, h in headers]

    ra, pa = load(a)
    rb, pb = load(b)
    json_diff(pa[0]["provenance"] if pa else None, pb[0]["provenance"] if pb else None,
              "provenance", out, counted=False)
    if len(ra) != len(rb):
        out.differ(f"records: {len(ra)} in A, {len(rb)} in B")
    same = 0
    for i, ((na, xa), (nb, xb)) in enumerate(zip(ra, rb, strict=False)):
        before = out.differences
        json_diff(xa, xb, f"record {i} (lines {na}/{nb})", out)
        same += out.differences == before
    for i in range(len(rb), len(ra)):
        out.differ(f"record {i} (line {ra[i][0]}) only in A", "-")
    for i in range(len(ra), len(rb)):
        out.differ(f"record {i} (line {rb[i][0]}) only in B", "+")
    out.same(f"{same} of {max(len(ra), len(rb))} records equal")
    return out.result("jsonl")


# -- checkpoints ------------------------------------------------------------------------------
def _load_checkpoint(path: Path) -> Any:
    from .torchfile import load_weights_only  # lazily: only checkpoint diffs pay for torch

    return load_weights_only(path, what="checkpoint")


def _is_tensor(x: Any) -> bool:
    return type(x).__module__.startswith("torch") and hasattr(x, "detach")


def _tensor_numpy(t: Any) -> np.ndarray:
    t = t.detach().cpu()
    try:
        return t.numpy()
    except TypeError:  # bfloat16 and friends have no numpy dtype
        return t.float().numpy()


def _flatten(obj: Any, path: str, leaves: dict[str, Any]) -> None:
    """Flatten dicts (and lists holding tensors or dicts) into ``path -> leaf``."""
    if isinstance(obj, Mapping):
        for k in obj:
            _flatten(obj[k], _join(path, k), leaves)
    elif isinstance(obj, (list, tuple)) and any(
        _is_tensor(v) or isinstance(v, (Mapping, list, tuple)) for v in obj
    ):
        for i, v in enumerate(obj):
            _flatten(v, _join(path, i), leaves)
    else:
        leaves[path] = obj


def checkpoint_content_hash(leaves: Mapping[str, Any]) -> str:
    """Hash of a flattened checkpoint's tensors and values (provenance already removed)."""
    h = hashlib.sha256()
    for name in sorted(leaves):
        value = leaves[name]
        if _is_tensor(value):
            hash_array_into(h, name, _tensor_numpy(value))
        elif isinstance(value, np.ndarray):
            hash_array_into(h, name, value)
        else:
            try:
                text = canonical_json(value)
            except TypeError:
                text = repr(value)
            h.update(f"{name}\0{text}\0".encode())
    return PREFIX + h.hexdigest()


def _diff_checkpoints(a: Path, b: Path) -> DiffResult:
    out = _Out()
    ca, cb = _load_checkpoint(a), _load_checkpoint(b)
    prov_a = ca.get("provenance") if isinstance(ca, Mapping) else None
    prov_b = cb.get("provenance") if isinstance(cb, Mapping) else None
    la: dict[str, Any] = {}
    lb: dict[str, Any] = {}
    strip = ("provenance", "content_hash")
    _flatten({k: v for k, v in ca.items() if k not in strip} if isinstance(ca, Mapping) else ca,
             "", la)
    _flatten({k: v for k, v in cb.items() if k not in strip} if isinstance(cb, Mapping) else cb,
             "", lb)
    ha, hb = checkpoint_content_hash(la), checkpoint_content_hash(lb)
    if ha == hb:
        out.same(f"content_hash {ha}")
    else:
        out.differ(f"content_hash: A {ha}, B {hb}")
    json_diff(to_jsonable(prov_a) if prov_a is not None else None,
              to_jsonable(prov_b) if prov_b is not None else None,
              "provenance", out, counted=False)
    equal_tensors = 0
    for name in sorted(set(la) | set(lb)):
        if name not in lb:
            out.differ(f"{name} only in A", "-")
            continue
        if name not in la:
            out.differ(f"{name} only in B", "+")
            continue
        va, vb = la[name], lb[name]
        if _is_tensor(va) and _is_tensor(vb):
            xa, xb = _tensor_numpy(va), _tensor_numpy(vb)
            if xa.shape != xb.shape or str(va.dtype) != str(vb.dtype):
                out.differ(f"{name}: A {tuple(xa.shape)} {va.dtype}, B {tuple(xb.shape)} "
                           f"{vb.dtype}")
                continue
            summary = array_summary(xa, xb)
            if summary is None:
                equal_tensors += 1
            else:
                out.differ(f"{name}: {summary}")
        elif _is_tensor(va) or _is_tensor(vb):
            out.differ(f"{name}: a tensor in only one of A and B")
        else:
            json_diff(to_jsonable_loose(va), to_jsonable_loose(vb), name, out)
    out.same(f"{equal_tensors} tensors equal")
    return out.result("checkpoint")


def to_jsonable_loose(value: Any) -> Any:
    """JSON form of a checkpoint leaf, falling back to ``repr`` for exotic values."""
    try:
        return to_jsonable(value)
    except TypeError:
        return repr(value)


# -- entry point ------------------------------------------------------------------------------
def diff_artifacts(a: str | os.PathLike[str], b: str | os.PathLike[str]) -> DiffResult:
    """Compare artifacts ``a`` and ``b`` of the same kind.

    ``equal`` is true when the content is the same (provenance may differ); ``lines`` is the
    report. InputError for missing/unreadable files or kinds that differ (a dataset vs a
    checkpoint).
    """
    ka, kb = detect_kind(a), detect_kind(b)
    if ka != kb:
        raise InputError(f"cannot compare a {ka} (A: {a}) with a {kb}", path=str(b))
    if ka == "dataset":
        return _diff_datasets(Path(a), Path(b))
    if ka in ("closure", "json"):
        return _diff_json(Path(a), Path(b), ka)
    if ka == "tasks":
        return _diff_tasks(Path(a), Path(b))
    if ka == "checkpoint":
        return _diff_checkpoints(Path(a), Path(b))
    return _diff_jsonl(a, b)
