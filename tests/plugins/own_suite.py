"""A plug-in's own test suite, using the conformance fixture that relest_opt registers with
pytest (tests/test_conformance.py runs it in a fresh pytest, beside wrong_plugin.py)."""

from wrong_plugin import Zeros


def test_pinv(conformance):
    assert conformance("pinv").passed


def test_zeros(conformance):
    conformance(Zeros)
