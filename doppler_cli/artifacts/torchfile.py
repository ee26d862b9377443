"""Reading ``.pt`` files safely: ``torch.load(weights_only=True)`` with one-line refusals.

doppler never executes a pickle. A file that is not a ``torch.save`` zip archive (a raw
pickle, say) is refused before torch sees it; an archive whose pickle names Python objects
(code: ``os.system``, a class of some module) is refused by torch's weights-only unpickler,
and the refusal says so plainly, without torch's advice to retry with ``weights_only=False``
(which would run that code) and without torch's warnings on stderr.
"""

from __future__ import annotations

import os
import re
import warnings
import zipfile
from pathlib import Path
from typing import Any

from doppler_cli.errors import InputError

_PICKLE_PROTO = 0x80  # the opcode a pickle of protocol 2 or later starts with
_GLOBAL = re.compile(r"GLOBAL ([\w.]+)")


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip()
    return text.splitlines()[0][:200] if text else type(exc).__name__


def load_weights_only(path: str | os.PathLike[str], *, what: str = "checkpoint") -> Any:
    """The object in the ``torch.save`` file ``path``, loaded on the CPU with
    ``weights_only=True``; InputError (one line) when it is not one or holds code."""
    p = Path(path)
    if not p.exists():
        raise InputError("no such file or directory", path=str(p))
    if not zipfile.is_zipfile(p):
        with open(p, "rb") as f:
            head = f.read(1)
        if head and head[0] == _PICKLE_PROTO:
            raise InputError(f"not a doppler {what} (a raw Python pickle, which doppler never "
                             "loads)", path=str(p))
        raise InputError(f"not a readable {what} (not a torch.save archive)", path=str(p))
    import pickle

    import torch  # lazily: only checkpoint readers pay for it

    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # torch's pickle-protocol advice is not for users
            return torch.load(p, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as exc:
        m = _GLOBAL.search(str(exc))
        if m:
            why = f"it holds code (pickled objects: {m.group(1)}), which doppler never loads"
        else:
            detail = str(exc).split("WeightsUnpickler error:", 1)[-1].strip().splitlines()
            why = (f"its pickle is more than tensors and plain values ("
                   f"{detail[0][:120] if detail else 'unsupported'}), and doppler never loads "
                   "pickled objects")
        raise InputError(f"not a doppler {what}: refused: {why}", path=str(p)) from None
    except Exception as exc:  # noqa: BLE001 - a damaged archive is bad input
        raise InputError(f"not a readable {what} ({_first_line(exc)})", path=str(p)) from None
