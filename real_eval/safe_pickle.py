"""Reading Bridge pickles without running code from them.

Bridge's `obs_dict.pkl`, `policy_out.pkl`, `agent_data.pkl`, its numpy layout (`out.npy`, an object array) and the
robot's remote protocol are all pickles, and unpickling can call any importable function. `RestrictedUnpickler`
admits numpy arrays, dtypes and scalars and builtin containers and values only; any other global is refused with an
`UnsafePickleError` naming the source, before anything is called.
"""

from __future__ import annotations

import _compat_pickle
import io
import pickle
import tokenize
from pathlib import Path
from typing import Any

import numpy as np

# (module, name) pairs a numpy/builtin pickle needs; numpy 2 moved numpy.core to numpy._core
_NUMPY = {("numpy", "ndarray"), ("numpy", "dtype"), ("numpy", "float64"), ("numpy", "float32"), ("numpy", "int64"),
          ("numpy", "int32"), ("numpy", "uint8"), ("numpy", "bool_")}
_NUMPY |= {(core, name) for core in ("numpy.core.multiarray", "numpy._core.multiarray")
           for name in ("_reconstruct", "scalar")}
_NUMPY |= {("numpy.core.numeric", "_frombuffer"), ("numpy._core.numeric", "_frombuffer")}
_BUILTINS = {("builtins", n) for n in ("dict", "list", "tuple", "set", "frozenset", "bytes", "bytearray", "str",
                                      "int", "float", "complex", "bool", "slice", "range")}
_BUILTINS |= {("_codecs", "encode"), ("collections", "OrderedDict")}  # bytes in protocol 2; ordered dicts
ALLOWED = frozenset(_NUMPY | _BUILTINS)


class UnsafePickleError(pickle.UnpicklingError):
    """A pickle asked for something other than numpy arrays and builtin containers."""


class RestrictedUnpickler(pickle.Unpickler):
    def __init__(self, file, source: str):
        super().__init__(file)
        self.source = source

    def find_class(self, module: str, name: str) -> Any:
        # protocols 0-2 write Python 2 names (`__builtin__.set`); map them as pickle itself would, then check
        if (module, name) in _compat_pickle.NAME_MAPPING:
            module, name = _compat_pickle.NAME_MAPPING[(module, name)]
        elif module in _compat_pickle.IMPORT_MAPPING:
            module = _compat_pickle.IMPORT_MAPPING[module]
        if (module, name) not in ALLOWED:
            raise UnsafePickleError(f"{self.source}: refused to load {module}.{name} (only numpy arrays and builtin "
                                    "containers are allowed in Bridge pickles; nothing was executed)")
        return super().find_class(module, name)


def loads(data: bytes, source: str = "<bytes>") -> Any:
    """Unpickle `data` with the restricted unpickler; errors name `source`."""
    try:
        return RestrictedUnpickler(io.BytesIO(data), source).load()
    except UnsafePickleError:
        raise
    except Exception as exc:  # truncated or corrupt: one error naming the file
        raise pickle.UnpicklingError(f"{source}: not a readable pickle ({type(exc).__name__}: {exc})") from exc


def load(path: str | Path) -> Any:
    path = Path(path)
    return loads(path.read_bytes(), str(path))


def load_object_npy(path: str | Path) -> Any:
    """An `np.save`d object array (Bridge's `out.npy`) read through the restricted unpickler, not `allow_pickle`."""
    path = Path(path)
    with open(path, "rb") as f:
        try:
            version = np.lib.format.read_magic(f)
            shape, _, dtype = (np.lib.format.read_array_header_1_0(f) if version == (1, 0)
                               else np.lib.format.read_array_header_2_0(f))
        except (ValueError, SyntaxError, TypeError, tokenize.TokenError) as exc:  # numpy parses the header's text
            raise pickle.UnpicklingError(f"{path}: not a .npy file ({exc})") from exc
        if dtype.hasobject:
            return loads(f.read(), str(path))
        values = np.fromfile(f, dtype=dtype)
        if values.size != int(np.prod(shape)):
            raise pickle.UnpicklingError(f"{path}: holds {values.size} values; its header says shape {shape}")
        return values.reshape(shape)
