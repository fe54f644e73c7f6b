"""The compiled path, the interpreted path and the disk cache of compiled models (kinematics.evaluate).

Every test here points the cache at its own temporary folder, so none depends on what earlier runs
left in the user's cache.
"""

from __future__ import annotations

import logging

import casadi as ca
import numpy as np
import pytest

from eqplan.kinematics import disk_cache, evaluate


def _function(scale: float = 2.0) -> ca.Function:
    x = ca.SX.sym("x", 3)
    return ca.Function("cache_probe", [x], [scale * ca.sin(x) + ca.dot(x, x)])


#: Generated C evaluates the same IEEE operations as CasADi's virtual machine in the same order except
#: where the C compiler contracts them (-O2 may fuse a multiply-add): a few ulps of values of order 1.
ULPS = 1e-14


@pytest.fixture
def cache(tmp_path, monkeypatch):
    root = tmp_path / "cache"
    monkeypatch.setenv(disk_cache.ENV, str(root))
    monkeypatch.delenv("EQPLAN_NO_JIT", raising=False)
    return root


def _values(f: ca.Function, x) -> np.ndarray:
    return np.asarray(f(x)).ravel()


def test_compiled_path_is_machine_code_with_the_interpreters_values(cache):
    f = _function()
    g = evaluate.compiled(f)
    assert g.class_name() == "External", "compiled() fell back to the virtual machine on a machine with a compiler"
    x = np.random.default_rng(1).uniform(-2, 2, 3)
    np.testing.assert_allclose(_values(g, x), _values(f, x), rtol=0, atol=ULPS * 10)


def test_the_two_single_configuration_builds_compute_the_same_bits(cache):
    """Every model is built with SINGLE_FLAGS except the node loop's tip model (HOT_FLAGS, for its call
    cost): both compute the same numbers to the bit, as IEEE arithmetic in the order the C code states
    (no -ffast-math, no FMA without -march) must; here the tip model and the body model of a 3 x 4 arm
    at 50 random configurations and targets."""
    import eqplan
    from eqplan.kinematics.body import BodyModel
    from eqplan.planners.base import TipModel

    assert evaluate.SINGLE_FLAGS != evaluate.HOT_FLAGS  # else this test compares a build with itself
    arm = eqplan.Arm(3, 4, (0.1, 0.12, 0.08), np.radians(20))
    rng = np.random.default_rng(9)
    for f in (TipModel(arm).function, BodyModel(arm).function):
        one, hot = (
            evaluate.FastFunction(evaluate.compile_function(f, flags))
            for flags in (evaluate.SINGLE_FLAGS, evaluate.HOT_FLAGS)
        )
        for _ in range(50):
            args = [rng.uniform(-0.4, 0.4, f.nnz_in(i)) for i in range(f.n_in())]
            a = [r.copy() for r in one(*args)]
            assert all(np.array_equal(x, y) for x, y in zip(a, hot(*args), strict=True)), f.name()


def test_second_compile_is_read_from_the_disk_cache_without_a_compiler(cache, monkeypatch):
    f = _function()
    first = evaluate.compile_function(f, evaluate.SINGLE_FLAGS)
    assert len(disk_cache.entries()) == 1
    assert not [p for p in cache.iterdir() if p.name.startswith(".tmp-")], "a temporary file was left"

    def no_compiler(*args):
        raise AssertionError("the compiler ran although the model was cached")

    monkeypatch.setattr(evaluate, "_run_compiler", no_compiler)
    second = evaluate.compile_function(_function(), evaluate.SINGLE_FLAGS)  # built afresh, same code
    x = np.array([0.3, -1.1, 0.7])
    assert np.array_equal(_values(first, x), _values(second, x))


def test_another_model_or_other_flags_get_another_entry(cache):
    evaluate.compile_function(_function(2.0), evaluate.SINGLE_FLAGS)
    evaluate.compile_function(_function(3.0), evaluate.SINGLE_FLAGS)
    evaluate.compile_function(_function(2.0), ["-O0"])  # other flags than SINGLE_FLAGS
    assert len(disk_cache.entries()) == 3
    three = evaluate.compile_function(_function(3.0), evaluate.SINGLE_FLAGS)
    np.testing.assert_allclose(_values(three, [0.0, 0.0, 1.0]), 3 * np.sin([0.0, 0.0, 1.0]) + 1.0, atol=ULPS)


def test_a_damaged_cached_model_is_compiled_again(cache, caplog):
    evaluate.compile_function(_function(), evaluate.SINGLE_FLAGS)
    (entry,) = disk_cache.entries()
    entry.write_bytes(b"not a shared library")
    with caplog.at_level(logging.WARNING, logger=evaluate.__name__):
        g = evaluate.compile_function(_function(), evaluate.SINGLE_FLAGS)
    assert "cannot be loaded" in caplog.text
    np.testing.assert_allclose(_values(g, [1.0, 2.0, 3.0]), _values(_function(), [1.0, 2.0, 3.0]), atol=ULPS * 100)
    assert entry.read_bytes()[:4] == b"\x7fELF"


def test_cache_off_writes_nothing_and_clear_removes_only_models(cache, monkeypatch):
    monkeypatch.setenv(disk_cache.ENV, "off")
    assert disk_cache.folder() is None
    evaluate.compile_function(_function(), evaluate.SINGLE_FLAGS)
    assert not cache.exists()
    monkeypatch.setenv(disk_cache.ENV, str(cache))
    evaluate.compile_function(_function(), evaluate.SINGLE_FLAGS)
    (cache / "notes.txt").write_text("mine")
    (cache / ".tmp-killed.so").write_bytes(b"")
    assert disk_cache.clear() == 1
    assert sorted(p.name for p in cache.iterdir()) == ["notes.txt"]


def test_interpreted_path_when_asked_or_when_compiling_fails(cache, monkeypatch, caplog):
    f = _function()
    monkeypatch.setenv("EQPLAN_NO_JIT", "1")
    assert evaluate.compiled(f) is f
    monkeypatch.delenv("EQPLAN_NO_JIT")
    monkeypatch.setenv("CC", "false")  # a compiler that always fails
    with caplog.at_level(logging.WARNING, logger=evaluate.__name__):
        g = evaluate.compiled(f)
    assert g is f and "could not compile cache_probe" in caplog.text
    assert not disk_cache.entries() and not [p for p in cache.glob(".tmp-*")]


@pytest.mark.parametrize("chunk", [4096, 512])
@pytest.mark.parametrize("rows", [10, 511, 513, 1023, 1024, 1025, 4096, 4097, 9000])
def test_batches_on_both_maps_equal_the_formula(rows, chunk):
    """Rows around the maps' sizes (a large map of ``chunk`` columns and the small one of 1024, or one
    map when ``chunk`` is smaller), against numpy: a product and a sine, the same double operations
    (the sine to libm's last bit)."""
    x = ca.SX.sym("x", 2)
    f = ca.Function("batch_probe", [x], [ca.vertcat(x[0] * x[1], ca.sin(x[0]))])
    batch = _probe_batches.setdefault(chunk, evaluate.BatchFunction(f, chunk=chunk))
    rows_in = np.random.default_rng(rows).normal(size=(rows, 2))
    out = batch(rows_in)
    np.testing.assert_allclose(out[:, 0], rows_in[:, 0] * rows_in[:, 1], rtol=0, atol=0)
    np.testing.assert_allclose(out[:, 1], np.sin(rows_in[:, 0]), rtol=0, atol=1e-16)


_probe_batches: dict = {}
