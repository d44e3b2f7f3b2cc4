"""The one place in the project that reads pickles: an Unpickler that admits data and nothing else.

Some dataset sources exist only as pickles (e.g. keypoint files of the Next / ACTEV pipeline).
``pickle.load`` runs whatever callable a file names, so a crafted file executes code. This
module's Unpickler resolves only

- builtins containers and scalars: ``dict``, ``list``, ``tuple``, ``set``, ``frozenset``,
  ``bytearray``, ``bytes`` (from data, not from a size: ``bytes(10**12)`` is refused), ``str``,
  ``int``, ``float``, ``complex``, ``bool``, ``slice`` and ``NoneType`` (not ``range``:
  ``list(range(10**10))`` would fill the memory);
- numpy arrays, scalars and dtypes as numpy pickles them (``numpy.core.multiarray._reconstruct``
  / ``scalar``, ``numpy.core.numeric._frombuffer`` for protocol-5 arrays, ``numpy.ndarray``,
  ``numpy.dtype``, and the ``numpy._core`` names of numpy >= 2). These are never handed to numpy
  as they are: numpy's own ``__setstate__`` trusts its input, and a pickle with a mutated array
  or dtype state crashes the interpreter (a segmentation fault, found by mutating valid keypoint
  pickles). Each resolves to a stand-in that records the pickled arguments and state; after
  loading, every stand-in is turned into a real array only when its dtype is a plain bool,
  integer, float, complex or fixed-width string type, its shape a tuple of counts and its bytes
  exactly as many as the shape and dtype need. Object arrays, structured dtypes and the
  ``numpy.dtypes`` classes are refused;
- ``collections.OrderedDict`` (plain data, as written by many preprocessing scripts);
- ``_codecs.encode``, which numpy uses to store array bytes in protocol-2 pickles written by
  Python 2 / ``encoding='latin1'`` readers; admitted for latin-1 only (other codecs compress or
  transform), so it only turns a str into bytes.

Any other global (``os.system``, ``subprocess.Popen``, ``builtins.eval``, a project class ...)
raises ``RestrictedPickleError`` naming the file and the refused ``module.name``; nothing is
called. A file that is not a readable data pickle (truncated, mutated, of an unknown encoding)
raises ``RestrictedPickleError`` too, naming the file and what failed; never another exception.
``numpy`` is imported only when a pickle names it.
"""

from __future__ import annotations

import io
import os
import pickle
import struct
from typing import Any, BinaryIO, Optional

_BUILTINS = {
    "dict", "list", "tuple", "set", "frozenset", "bytearray", "bytes", "str", "int", "float",
    "complex", "bool", "slice", "NoneType",
}
_NUMPY_MODULES = ("numpy.core.multiarray", "numpy._core.multiarray")
_NUMPY_NUMERIC = ("numpy.core.numeric", "numpy._core.numeric")
_DTYPE_KINDS = "biufcSU"  # bool, signed / unsigned int, float, complex, bytes, str
_UNREADABLE = (pickle.UnpicklingError, EOFError, AttributeError, ImportError, LookupError, TypeError, ValueError,
               ArithmeticError, MemoryError, RecursionError)


class RestrictedPickleError(pickle.UnpicklingError):
    """A pickle names a global outside the allowed set, or cannot be read as data."""


class RestrictedUnpickler(pickle._Unpickler):
    """The pure-Python ``pickle`` Unpickler whose ``find_class`` admits builtins containers/scalars and
    numpy arrays only.

    Not the C one: its memo is an array that a ``LONG_BINPUT 680825748`` in a mutated file grows
    to gigabytes (20 s and 5 GB for a 1 kB file); the Python one keeps the memo in a dict.
    """

    def __init__(self, file: BinaryIO, *, source: str = "<pickle>", encoding: str = "ASCII"):
        super().__init__(file, encoding=encoding)
        self.source = source
        self._size = len(file.getbuffer()) if isinstance(file, io.BytesIO) else None

    def _load_bytearray8(self):
        # pickle's own allocates bytearray(length) before reading: 2**40 from a 1 kB file is refused here
        (length,) = struct.unpack("<Q", self.read(8))
        if self._size is not None and length > self._size:
            raise RestrictedPickleError(f"{self.source}: BYTEARRAY8 of {length} bytes in a {self._size}-byte pickle")
        data = bytearray(length)
        self.readinto(data)
        self.append(data)

    dispatch = dict(pickle._Unpickler.dispatch)
    dispatch[pickle.BYTEARRAY8[0]] = _load_bytearray8

    def find_class(self, module: str, name: str):  # noqa: D401 - pickle API
        if module in ("builtins", "__builtin__") and name in _BUILTINS:
            if name == "NoneType":
                return type(None)
            import builtins

            return _data_only(getattr(builtins, name)) if name in ("bytes", "bytearray") else getattr(builtins, name)
        if module == "collections" and name == "OrderedDict":
            import collections

            return collections.OrderedDict
        if module == "_codecs" and name == "encode":
            return _latin1_encode
        if module in _NUMPY_MODULES and name == "_reconstruct":
            return _ArrayStandIn
        if module in _NUMPY_MODULES and name == "scalar":
            return _ScalarStandIn
        if module in _NUMPY_NUMERIC and name == "_frombuffer":
            return _BufferStandIn
        if module == "numpy" and name == "dtype":
            return _DTypeStandIn
        if module == "numpy" and name == "ndarray":
            return _NDARRAY
        raise RestrictedPickleError(
            f"{self.source}: refused global {module}.{name}; this reader admits only builtins "
            f"containers/scalars and numpy arrays/dtypes (a pickle that names other code is not "
            f"loaded, since unpickling it would run that code)"
        )

    def persistent_load(self, pid):
        raise RestrictedPickleError(f"{self.source}: refused persistent id {pid!r}; only plain data is admitted")


class _Refused(Exception):
    """A stand-in whose pickled arguments or state do not describe plain data."""


def _data_only(cls):
    """``bytes`` / ``bytearray`` called with data; ``bytes(10**12)`` would allocate a terabyte."""
    def make(*args):
        if args and isinstance(args[0], int):
            raise _Refused(f"{cls.__name__}({args[0]}): a size where data was expected")
        return cls(*args)

    return make


def _latin1_encode(text, encoding="latin1", errors="strict"):
    """``_codecs.encode`` as numpy's protocol-2 pickles use it: str -> bytes in latin-1, nothing else."""
    if not isinstance(text, str) or str(encoding).lower().replace("-", "").replace("_", "") not in ("latin1",
                                                                                                     "iso88591"):
        raise _Refused(f"_codecs.encode with {str(encoding)[:20]!r}; only a str in latin1 is admitted")
    return text.encode("latin1", errors)


_NDARRAY = object()  # what ``numpy.ndarray`` resolves to: only ``_reconstruct`` may take it


class _DTypeStandIn:
    """``numpy.dtype(spec, align, copy)`` plus its BUILD state; ``real()`` checks and makes the dtype."""

    def __init__(self, spec, align=False, copy=False):
        self.spec, self.byteorder = spec, None

    def __setstate__(self, state):
        if not isinstance(state, tuple) or len(state) < 5 or any(v is not None for v in state[2:5]):
            raise _Refused("a dtype with sub-arrays or fields")
        self.byteorder = state[1]

    def real(self):
        import numpy as np

        if not isinstance(self.spec, str) or not self.spec or self.spec[0] not in _DTYPE_KINDS:
            raise _Refused(f"dtype {self.spec!r}; only bool, integer, float, complex and string dtypes")
        dt = np.dtype(self.spec)
        if self.byteorder in ("<", ">"):
            dt = dt.newbyteorder(self.byteorder)
        elif self.byteorder not in (None, "|", "="):
            raise _Refused(f"dtype byte order {self.byteorder!r}")
        return dt


def _dtype(value):
    if not isinstance(value, _DTypeStandIn):
        raise _Refused(f"{type(value).__name__} where a dtype was expected")
    return value.real()


def _shape(value) -> tuple:
    if not isinstance(value, tuple) or not all(type(n) is int and n >= 0 for n in value):
        raise _Refused(f"array shape {value!r}; expected a tuple of counts")
    return value


def _array(data, dtype, shape, order: str):
    import numpy as np

    if isinstance(data, str):  # Python 2 byte strings read with encoding='latin1'
        data = data.encode("latin1")
    if isinstance(data, pickle.PickleBuffer):
        data = data.raw()
    if not isinstance(data, (bytes, bytearray, memoryview)):
        raise _Refused(f"array data of type {type(data).__name__}; object arrays are not admitted")
    need = dtype.itemsize
    for n in shape:
        need *= n
    if memoryview(data).nbytes != need:
        raise _Refused(f"array of shape {list(shape)} and dtype {dtype} with {memoryview(data).nbytes} bytes; "
                       f"it needs {need}")
    return np.frombuffer(data, dtype=dtype).reshape(shape, order=order).copy()


class _ArrayStandIn:
    """``_reconstruct(ndarray, shape, dtype)`` plus the array's BUILD state."""

    def __init__(self, cls=None, shape=None, dtype=None):
        if cls is not _NDARRAY:
            raise _Refused("_reconstruct of a class other than numpy.ndarray")
        self.state = None

    def __setstate__(self, state):
        self.state = state

    def real(self):
        state = self.state
        if isinstance(state, tuple) and len(state) == 5:
            state = state[1:]  # (version, shape, dtype, is_fortran, data)
        if not isinstance(state, tuple) or len(state) != 4:
            raise _Refused("an array without its (shape, dtype, order, data) state")
        shape, dtype, fortran, data = state
        return _array(data, _dtype(dtype), _shape(shape), "F" if fortran else "C")


class _ScalarStandIn:
    """``scalar(dtype, data)``: a numpy scalar of a plain dtype."""

    def __init__(self, dtype, data=None):
        self.dtype, self.data = dtype, data

    def real(self):
        return _array(self.data, _dtype(self.dtype), (), "C")[()]


class _BufferStandIn:
    """``_frombuffer(buffer, dtype, shape, order)`` of protocol-5 arrays."""

    def __init__(self, buffer, dtype, shape, order="C"):
        self.args = (buffer, dtype, shape, order)

    def real(self):
        buffer, dtype, shape, order = self.args
        if order not in ("C", "F"):
            raise _Refused(f"array order {order!r}")
        return _array(buffer, _dtype(dtype), _shape(shape), order)


_STAND_INS = (_DTypeStandIn, _ArrayStandIn, _ScalarStandIn, _BufferStandIn)


def _resolve(obj, memo: dict):
    """``obj`` with every stand-in replaced by the real array, scalar or dtype (shared objects once)."""
    if isinstance(obj, (str, bytes, int, float, complex, bool, type(None))):
        return obj
    key = id(obj)
    if key in memo:
        return memo[key]
    if isinstance(obj, _STAND_INS):
        memo[key] = out = obj.real()
    elif isinstance(obj, list):
        memo[key] = out = []
        out.extend(_resolve(v, memo) for v in obj)
    elif isinstance(obj, dict):  # dict and OrderedDict
        memo[key] = out = type(obj)()
        for k, v in obj.items():
            out[_resolve(k, memo)] = _resolve(v, memo)
    elif isinstance(obj, (tuple, set, frozenset)):
        memo[key] = out = type(obj)(_resolve(v, memo) for v in obj)
    else:  # bytearray, slice, range, a class: plain data already
        out = obj
    return out


def load(file: BinaryIO, *, source: Optional[str] = None, encoding: str = "ASCII") -> Any:
    """Read one pickle from an open binary file with the restricted Unpickler."""
    src = source or getattr(file, "name", "<pickle>")
    try:
        # from memory: a length field of 2**60 then reads what is there, never allocates 2**60 bytes
        data = io.BytesIO(file.read())
        return _resolve(RestrictedUnpickler(data, source=str(src), encoding=encoding).load(), {})
    except RestrictedPickleError:
        raise
    except _Refused as exc:
        raise RestrictedPickleError(f"{src}: not a plain-data pickle ({exc})") from None
    except _UNREADABLE as exc:
        raise RestrictedPickleError(f"{src}: not a readable data pickle ({type(exc).__name__}: {exc})") from None


def loads(data: bytes, *, source: str = "<bytes>", encoding: str = "ASCII") -> Any:
    return load(io.BytesIO(data), source=source, encoding=encoding)


def load_path(path: str | os.PathLike, *, encoding: str = "ASCII") -> Any:
    """Read a pickle file; Python-2 pickles of numpy arrays need ``encoding='latin1'``."""
    with open(path, "rb") as f:
        return load(f, source=str(path), encoding=encoding)


def dumps(obj: Any, protocol: int = 2) -> bytes:
    """Pickle plain data (writing is safe; kept here so that this stays the one module using pickle).

    Protocol 2 is what Python 2 preprocessing scripts (Next's) wrote; tests use it to write
    fixtures in those formats.
    """
    return pickle.dumps(obj, protocol=protocol)
