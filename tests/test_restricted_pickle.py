"""The restricted unpickler admits builtins containers/scalars and numpy arrays, nothing else."""

import collections

import numpy as np
import pytest

from socialpose_core import restricted_pickle as rp


def test_round_trip_of_data():
    data = {"a": [1, 2.5, None, True], "b": (b"x", "y"), "c": {1, 2}, "d": frozenset([3]), "e": complex(1, 2),
            "arr": np.arange(12, dtype=np.float32).reshape(3, 4), "i": np.int64(7), "f": np.float64(0.5),
            "o": collections.OrderedDict([("k", np.zeros((17, 3)))])}
    for protocol in (0, 2, 4, 5):
        out = rp.loads(rp.dumps(data, protocol=protocol))
        assert out["a"] == data["a"] and out["c"] == {1, 2} and out["e"] == complex(1, 2)
        np.testing.assert_array_equal(out["arr"], data["arr"])
        assert out["arr"].dtype == np.float32 and out["i"] == 7
        assert out["o"]["k"].shape == (17, 3)


def test_python2_style_numpy_pickle(tmp_path):
    # a protocol-2 pickle of a dict of arrays, as Next's Python 2 preprocessing wrote them
    f = tmp_path / "kp.p"
    f.write_bytes(rp.dumps({"12_3": np.ones((17, 3))}, protocol=2))
    out = rp.load_path(f, encoding="latin1")
    np.testing.assert_array_equal(out["12_3"], np.ones((17, 3)))


@pytest.mark.parametrize("payload, refused", [
    (b"cos\nsystem\n(S'echo pwned'\ntR.", "os.system"),
    (b"cposix\nsystem\n(S'echo pwned'\ntR.", "posix.system"),
    (b"cbuiltins\neval\n(S'1+1'\ntR.", "builtins.eval"),
    (b"c__builtin__\ngetattr\n(c__builtin__\ndict\nS'keys'\ntR.", "__builtin__.getattr"),
    (b"csubprocess\nPopen\n((S'ls'\nltR.", "subprocess.Popen"),
    (b"cnumpy\nload\n(S'x'\ntR.", "numpy.load"),
])
def test_refuses_code(tmp_path, payload, refused):
    f = tmp_path / "evil.p"
    f.write_bytes(payload)
    with pytest.raises(rp.RestrictedPickleError) as exc:
        rp.load_path(f)
    assert str(f) in str(exc.value) and f"refused global {refused}" in str(exc.value)


def test_refuses_reduce_through_numpy_object_arrays():
    # an object array whose element is a callable reference must still go through find_class
    payload = rp.dumps(np.array([len], dtype=object))
    with pytest.raises(rp.RestrictedPickleError, match=r"refused global (__builtin__|builtins)\.len"):
        rp.loads(payload, source="obj.p")


def test_garbage_is_a_clear_error():
    with pytest.raises(rp.RestrictedPickleError, match="bad.p: not a readable data pickle"):
        rp.loads(b"\x80\x02not a pickle", source="bad.p")


def _mutations(data: bytes, count: int, seed: int):
    import random

    rng = random.Random(seed)
    for _ in range(count):
        b = bytearray(data)
        for _ in range(rng.randint(1, 4)):
            i = rng.randrange(len(b))
            op = rng.random()
            if op < 0.5:
                b[i] = rng.randrange(256)
            elif op < 0.75:
                del b[i]
            else:
                b.insert(i, rng.randrange(256))
        yield bytes(b)


def test_mutated_array_pickles_are_errors_never_crashes():
    # numpy's own __setstate__ trusts its input: before the stand-ins, some of these mutations
    # crashed the interpreter (segmentation fault) or raised SystemError / RuntimeError
    data = {"36_1": np.ones((17, 3)), "48_2": np.zeros((17, 3), np.float32), "n": np.int64(3)}
    for protocol in (0, 2, 5):
        for b in _mutations(rp.dumps(data, protocol=protocol), 300, protocol):
            try:
                rp.loads(b, source="m.p", encoding="latin1")
            except rp.RestrictedPickleError as exc:
                assert str(exc).startswith("m.p: ")


def test_plain_data_arrays_only():
    # an array state whose bytes do not match its shape, an object array, a structured dtype
    class Fake:
        def __init__(self, state):
            self.state = state

        def __reduce__(self):
            return np.ndarray.__reduce__(np.zeros(0))[0], (np.ndarray, (0,), b"b"), self.state

    short = rp.dumps(Fake((1, (1000,), np.dtype("f8"), False, b"\0" * 8)), protocol=2)
    with pytest.raises(rp.RestrictedPickleError, match=r"shape \[1000\] and dtype float64 with 8 bytes; it needs 8000"):
        rp.loads(short, source="s.p")
    with pytest.raises(rp.RestrictedPickleError, match="dtype 'O8'; only bool, integer, float"):
        rp.loads(rp.dumps(np.array([1, "x"], dtype=object)), source="o.p")
    with pytest.raises(rp.RestrictedPickleError, match="sub-arrays or fields"):
        rp.loads(rp.dumps(np.zeros(2, dtype=[("a", "f4")])), source="r.p")


def test_sizes_and_memo_indices_do_not_allocate():
    # bytes(10**12) would allocate a terabyte; a memo index of 680825748 made the C unpickler
    # grow its memo to 5 GB (20 s for a 1 kB file)
    with pytest.raises(rp.RestrictedPickleError, match=r"bytes\(1000000000000\): a size"):
        rp.loads(b"c__builtin__\nbytes\n(I1000000000000\ntR.", source="b.p")
    with pytest.raises(rp.RestrictedPickleError, match="refused global builtins.range"):
        rp.loads(b"cbuiltins\nrange\n(I10000000000\ntR.", source="r.p")
    import time

    start = time.perf_counter()
    try:
        rp.loads(b"\x80\x04]r\x14\x7f\x94(.", source="memo.p")  # LONG_BINPUT 680825748
    except rp.RestrictedPickleError:
        pass
    assert time.perf_counter() - start < 1.0


def test_bytearray8_length_beyond_the_file_is_refused_before_allocating():
    # pickle's own BYTEARRAY8 allocates bytearray(length) first: 6.5 GB for a mutated 1 kB file
    import struct

    assert rp.loads(rp.dumps(bytearray(b"abc"), protocol=5)) == bytearray(b"abc")
    with pytest.raises(rp.RestrictedPickleError, match=r"a.p: BYTEARRAY8 of 1099511627776 bytes in a 14-byte"):
        rp.loads(b"\x80\x05\x96" + struct.pack("<Q", 2**40) + b"xx.", source="a.p")
