"""The restricted unpickler: what Bridge pickles hold loads exactly; any other global is refused before it runs."""

import collections
import io
import pickle
import sys

import numpy as np
import pytest

from real_eval import safe_pickle


def global_call_pickle(module: str, name: str, *args: str) -> bytes:
    """A protocol-0 pickle that calls module.name(*args) when loaded: GLOBAL, a tuple of strings, REDUCE."""
    strings = b"".join(b"V" + a.encode("raw_unicode_escape") + b"\n" for a in args)
    return b"c" + module.encode() + b"\n" + name.encode() + b"\n(" + strings + b"tR."


def stack_global_pickle(module: str, name: str, *args: str) -> bytes:
    """The same call through protocol 4's STACK_GLOBAL opcode, which reaches find_class by another path."""
    out = io.BytesIO()
    out.write(b"\x80\x04")
    for text in (module, name):
        data = text.encode()
        out.write(b"\x8c" + bytes([len(data)]) + data)  # SHORT_BINUNICODE
    out.write(b"\x93(")  # STACK_GLOBAL, MARK
    for text in args:
        data = text.encode()
        out.write(b"\x8c" + bytes([len(data)]) + data)
    out.write(b"tR.")
    return out.getvalue()


def dangerous_calls(marker):
    """(module, name, args): each would create `marker` (or import what could) if the unpickler let it run."""
    code = f"open({str(marker)!r}, 'w').close()"
    return [
        ("builtins", "eval", (code,)),
        ("builtins", "exec", (code,)),
        ("builtins", "compile", (code, "x", "exec")),
        ("builtins", "open", (str(marker), "w")),
        ("builtins", "getattr", ("os", "system")),
        ("builtins", "__import__", ("os",)),
        ("builtins", "setattr", ("x", "y", "z")),
        ("builtins", "globals", ()),
        ("builtins", "breakpoint", ()),
        ("os", "system", (f"touch {marker}",)),
        ("posix", "system", (f"touch {marker}",)),
        ("subprocess", "Popen", (f"touch {marker}",)),
        ("subprocess", "check_call", (f"touch {marker}",)),
        ("shutil", "rmtree", (str(marker),)),
        ("importlib", "import_module", ("os",)),
        ("pickle", "loads", ("x",)),
        ("numpy", "load", (str(marker),)),
        ("numpy", "save", (str(marker), "x")),
        ("numpy", "fromfile", (str(marker),)),
        ("numpy", "frompyfunc", ("x", "1", "1")),
        ("numpy.lib.npyio", "load", (str(marker),)),
        ("numpy.testing", "assert_equal", ("a", "b")),
        ("numpy.f2py", "compile", (code,)),
        ("numpy.distutils.exec_command", "exec_command", (f"touch {marker}",)),
    ]


@pytest.mark.parametrize("build", [global_call_pickle, stack_global_pickle])
def test_every_dangerous_callable_is_refused_and_nothing_runs(tmp_path, build):
    marker = tmp_path / "pwned"
    for module, name, args in dangerous_calls(marker):
        with pytest.raises(safe_pickle.UnsafePickleError, match=rf"evil.pkl: refused to load {module}\.{name} "):
            safe_pickle.loads(build(module, name, *args), "evil.pkl")
        assert not marker.exists(), f"{module}.{name} ran"
    # refusal comes before any import: a module that does not exist is refused, not looked up
    with pytest.raises(safe_pickle.UnsafePickleError, match="refused to load no_such_module_xyz.run"):
        safe_pickle.loads(build("no_such_module_xyz", "run"), "evil.pkl")
    assert "no_such_module_xyz" not in sys.modules


def test_allowed_names_are_exactly_the_numpy_and_builtin_containers():
    builtins_allowed = {name for module, name in safe_pickle.ALLOWED if module == "builtins"}
    assert builtins_allowed == {"dict", "list", "tuple", "set", "frozenset", "bytes", "bytearray", "str", "int",
                                "float", "complex", "bool", "slice", "range"}
    modules = {module for module, _ in safe_pickle.ALLOWED}
    assert modules <= {"builtins", "numpy", "numpy.core.multiarray", "numpy._core.multiarray", "numpy.core.numeric",
                       "numpy._core.numeric", "_codecs", "collections"}


@pytest.mark.parametrize("protocol", [0, 2, 4, 5])
def test_what_bridge_pickles_hold_round_trips(protocol):
    obj = {
        "full_state": np.linspace(0, 1, 14, dtype=np.float64).reshape(2, 7),
        "qpos": np.arange(6, dtype=np.float32),
        "images": np.zeros((2, 4, 4, 3), np.uint8),
        "index": np.int64(7), "count": np.int32(3), "ok": np.bool_(True), "scale": np.float32(0.5),
        "ratio": np.float64(0.25), "flags": np.array([True, False]),
        "ordered": collections.OrderedDict(a=1), "raw": b"\x00\xffjpeg", "set": {1, 2}, "frozen": frozenset({3}),
        "nested": [(1, 2.5, "x", None, complex(1, 2))], "range": range(3), "slice": slice(1, 5),
        "buffer": bytearray(b"ab"),
    }
    loaded = safe_pickle.loads(pickle.dumps(obj, protocol=protocol), "ok.pkl")
    assert loaded.keys() == obj.keys()
    for key, value in obj.items():
        if isinstance(value, np.ndarray):
            np.testing.assert_array_equal(loaded[key], value)
            assert loaded[key].dtype == value.dtype
        else:
            assert loaded[key] == value and type(loaded[key]) is type(value), key


def test_truncated_or_corrupt_pickles_give_one_error_naming_the_source(tmp_path):
    data = pickle.dumps({"state": np.zeros(7)})
    for broken in (data[: len(data) // 2], b"not a pickle at all", b""):
        with pytest.raises(pickle.UnpicklingError, match=r"^obs.pkl: not a readable pickle"):
            safe_pickle.loads(broken, "obs.pkl")
    path = tmp_path / "obs_dict.pkl"
    path.write_bytes(data[:10])
    with pytest.raises(pickle.UnpicklingError, match=f"^{path}: not a readable pickle"):
        safe_pickle.load(path)


def test_object_npy_goes_through_the_restricted_unpickler_and_plain_npy_loads(tmp_path):
    trajectories = np.array([{"actions": np.ones((2, 7))}, {"actions": np.zeros((1, 7))}], dtype=object)
    np.save(tmp_path / "out.npy", trajectories, allow_pickle=True)
    loaded = safe_pickle.load_object_npy(tmp_path / "out.npy")
    assert len(loaded) == 2 and loaded[0]["actions"].shape == (2, 7)
    plain = np.arange(12, dtype=np.int16).reshape(3, 4)
    np.save(tmp_path / "plain.npy", plain)
    np.testing.assert_array_equal(safe_pickle.load_object_npy(tmp_path / "plain.npy"), plain)
    (tmp_path / "junk.npy").write_bytes(b"definitely not npy")
    with pytest.raises(pickle.UnpicklingError, match="junk.npy: not a .npy file"):
        safe_pickle.load_object_npy(tmp_path / "junk.npy")


def test_refusal_message_says_what_is_allowed_and_that_nothing_ran():
    with pytest.raises(safe_pickle.UnsafePickleError) as info:
        safe_pickle.loads(global_call_pickle("os", "system", "true"))
    assert str(info.value) == ("<bytes>: refused to load os.system (only numpy arrays and builtin containers are "
                               "allowed in Bridge pickles; nothing was executed)")
    with pytest.raises(pickle.UnpicklingError, match=r"^<bytes>: not a readable pickle \((EOFError|UnpicklingError)"):
        safe_pickle.loads(b"\x80\x04")


def test_load_reads_a_file(tmp_path):
    path = tmp_path / "policy_out.pkl"
    path.write_bytes(pickle.dumps([{"actions": np.ones(7)}]))
    np.testing.assert_array_equal(safe_pickle.load(path)[0]["actions"], np.ones(7))


def test_object_npy_in_format_version_2_and_refusals_name_the_file(tmp_path):
    path = tmp_path / "v2.npy"
    with open(path, "wb") as f:
        np.lib.format.write_array(f, np.array([{"a": 1}], dtype=object), version=(2, 0), allow_pickle=True)
    assert safe_pickle.load_object_npy(path)[0] == {"a": 1}
    plain = tmp_path / "v2plain.npy"
    with open(plain, "wb") as f:
        np.lib.format.write_array(f, np.arange(5, dtype=np.int32), version=(2, 0))
    np.testing.assert_array_equal(safe_pickle.load_object_npy(plain), np.arange(5))

    class Exploit:
        def __reduce__(self):
            return (print, ("ran",))

    bad = tmp_path / "out.npy"
    np.save(bad, np.array([Exploit()], dtype=object), allow_pickle=True)
    with pytest.raises(safe_pickle.UnsafePickleError, match=f"^{bad}: refused to load builtins.print"):
        safe_pickle.load_object_npy(bad)
