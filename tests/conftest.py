"""Suite-wide: a contained exception fails the test that caused it.

The autopilot contains a handler that raises (`autopilot.incidents`: reported, the message dropped)
so no input can take it down; in the test suite that must still be a failure, so
AMV_STRICT_CONTAINMENT=1 makes it raise again, here and in every process the tests start (they
inherit the environment). A test about containment itself asks for `contained_exceptions_allowed`.
"""

from __future__ import annotations

import os

import pytest

from autopilot.incidents import STRICT_ENV

os.environ[STRICT_ENV] = "1"


@pytest.fixture
def contained_exceptions_allowed(monkeypatch):
    """This test provokes contained exceptions on purpose: they are reported, not raised."""
    monkeypatch.setenv(STRICT_ENV, "0")

