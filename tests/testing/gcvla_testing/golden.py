"""The golden rule files (tests/golden/): cases with their outcomes that the
C++ and the Python suites both read, so that the two implementations of one
rule cannot drift apart."""

import json
import os

GOLDEN_DIR = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..",
                          "..", "golden")


def path(name):
    return os.path.join(GOLDEN_DIR, name)


def load(name):
    """The parsed JSON of tests/golden/<name>."""
    with open(path(name), encoding="utf-8") as f:
        return json.load(f)
