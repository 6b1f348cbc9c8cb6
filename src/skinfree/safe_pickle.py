"""Reading the field's pickle files (VTO sequences, SMPL model files) without ever running their code.

A pickle is a program: loading one with :func:`pickle.load` may call any importable function (a file whose
``__reduce__`` returns ``os.system`` runs a shell command). :func:`load_pickle` resolves only a short list of
classes -- numpy arrays, scalars and dtypes, and the plain containers -- and refuses every other name with
an error that says which one it was, before anything is called. Two kinds of foreign objects found in real
model files are read as data, never imported: chumpy ``Ch`` arrays (the original SMPL ``.pkl`` files) and
scipy sparse matrices (their ``J_regressor``); both become dense numpy arrays.
"""

from __future__ import annotations

import io
import os
import pickle
from pathlib import Path
from typing import Any

import numpy as np

from skinfree.errors import SkinfreeError
from skinfree.io import read_bytes

# (module, name) pairs that rebuild numpy arrays, scalars and dtypes (numpy 1 and numpy 2 spellings).
_NUMPY = {
    ("numpy.core.multiarray", "_reconstruct"),
    ("numpy._core.multiarray", "_reconstruct"),
    ("numpy.core.multiarray", "scalar"),
    ("numpy._core.multiarray", "scalar"),
    ("numpy", "ndarray"),
    ("numpy", "dtype"),
    ("numpy.core.numeric", "_frombuffer"),
    ("numpy._core.numeric", "_frombuffer"),
}
# Plain containers and values (py2 pickles name them __builtin__; fix_imports maps that to builtins).
_BUILTINS = {"list", "dict", "tuple", "set", "frozenset", "bytearray", "complex", "slice", "range", "object"}
_SPARSE_FORMATS = ("csc_matrix", "csr_matrix", "coo_matrix", "csc_array", "csr_array", "coo_array")


class _Refused(pickle.UnpicklingError):
    """A name outside the allowed list (raised before anything is called)."""


class _Opaque:
    """A foreign object read as data: remembers its class name and pickled state, runs nothing."""

    source = "?"
    state: Any = None  # protocol 2+ pickles create the object without calling __init__

    def __setstate__(self, state: Any) -> None:
        self.state = state


class _Chumpy(_Opaque):
    kind = "chumpy"


class _Sparse(_Opaque):
    kind = "sparse"


def _shim(base: type, module: str, name: str) -> type:
    return type(name, (base,), {"source": f"{module}.{name}"})


def _reconstructor(cls, base, state):
    """``copyreg._reconstructor`` restricted to our shim classes (how protocol 0/1 pickles rebuild objects)."""
    if not (isinstance(cls, type) and issubclass(cls, _Opaque)) or base is not object:
        raise _Refused("refused object reconstruction of a class that is not plain data")
    return cls()


class _RestrictedUnpickler(pickle.Unpickler):
    """Resolves numpy arrays and plain containers only; everything else raises before it can run."""

    def __init__(self, file, allow_foreign: bool) -> None:
        super().__init__(file, encoding="latin1")  # py2 pickles store numpy buffers as str
        self.allow_foreign = allow_foreign

    def find_class(self, module: str, name: str):
        if (module, name) in _NUMPY:
            return super().find_class(module, name)
        if module in ("builtins", "__builtin__") and name in _BUILTINS:
            return super().find_class("builtins", name)
        if module == "_codecs" and name == "encode":  # how protocol-2 pickles written by python 3 store bytes
            return super().find_class(module, name)
        if module in ("copy_reg", "copyreg") and name == "_reconstructor":
            return _reconstructor
        if self.allow_foreign:
            if module.split(".")[0] == "chumpy":
                return _shim(_Chumpy, module, name)
            if module.startswith("scipy.sparse") and name in _SPARSE_FORMATS:
                return _shim(_Sparse, module, name)
        raise _Refused(f"refused to load {module}.{name}: only numpy arrays and plain containers are allowed")


def _dense(obj: Any, where: str) -> Any:
    """Replace chumpy / sparse placeholders (recursively in containers) with numpy arrays."""
    if isinstance(obj, _Chumpy):
        state = obj.state if isinstance(obj.state, dict) else {}
        x = state.get("x")  # a plain Ch keeps its value in the attribute x
        if x is None or type(obj).__name__ != "Ch":
            raise SkinfreeError(f"{where} holds a chumpy expression ({obj.source}) rather than a plain array; "
                                "export the model with numpy arrays (.npz) first")
        return np.asarray(_dense(x, where))
    if isinstance(obj, _Sparse):
        import scipy.sparse as sp

        s = obj.state if isinstance(obj.state, dict) else {}
        try:
            shape = tuple(int(n) for n in s.get("_shape", s.get("shape")))
            if "indptr" in s:
                cls = sp.csc_matrix if obj.source.endswith(("csc_matrix", "csc_array")) else sp.csr_matrix
                m = cls((s["data"], s["indices"], s["indptr"]), shape=shape)
            else:
                m = sp.coo_matrix((s["data"], (s["row"], s["col"])), shape=shape)
            return np.asarray(m.toarray())
        except (KeyError, TypeError, ValueError) as e:
            raise SkinfreeError(f"{where} holds a sparse matrix ({obj.source}) that cannot be read: {e}") from None
    if isinstance(obj, dict):
        return {k: _dense(v, where) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return type(obj)(_dense(v, where) for v in obj)
    return obj


def load_pickle(path: str | os.PathLike, *, allow_foreign: bool = False) -> Any:
    """Load a pickle file holding only numpy arrays and plain containers (dict, list, str, numbers...).

    Args:
        path: the ``.pkl`` file.
        allow_foreign: also read chumpy ``Ch`` arrays and scipy sparse matrices as dense numpy arrays
            (for SMPL model files); their code is never imported.

    Raises:
        SkinfreeError: the file is missing or unreadable, or names any other class (the message says which);
            nothing in the file has been called by then.
    """
    path = Path(path)
    data = read_bytes(path)
    try:
        obj = _RestrictedUnpickler(io.BytesIO(data), allow_foreign).load()
    except _Refused as e:
        raise SkinfreeError(f"{path}: {e}") from None
    except Exception as e:  # truncated or not a pickle at all: EOFError, ValueError, KeyError...
        raise SkinfreeError(f"{path} is not a readable pickle file ({type(e).__name__}: {e})") from None
    return _dense(obj, str(path))
