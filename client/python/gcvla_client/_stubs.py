"""Finds the gcvla.v1 stubs the build generates (never committed).

The CMake target `gcvla_python_stubs` writes policy_pb2.py and
policy_pb2_grpc.py into <build>/python/gcvla/v1/. They are found, in order:
on sys.path already; in $GCVLA_PYTHON_STUBS (the <build>/python folder);
in <repo>/build*/python next to this checkout.
"""

import glob
import importlib
import os
import sys


def _try_import():
    try:
        pb2 = importlib.import_module("gcvla.v1.policy_pb2")
        grpc_mod = importlib.import_module("gcvla.v1.policy_pb2_grpc")
        return pb2, grpc_mod
    except ImportError:
        return None


def _candidates():
    env = os.environ.get("GCVLA_PYTHON_STUBS")
    if env:
        yield env
    repo = os.path.abspath(os.path.join(os.path.dirname(__file__), "..", "..",
                                        ".."))
    for d in sorted(glob.glob(os.path.join(repo, "build*", "python"))):
        yield d


def load():
    found = _try_import()
    if found:
        return found
    for directory in _candidates():
        if os.path.isfile(os.path.join(directory, "gcvla", "v1",
                                       "policy_pb2.py")):
            sys.path.insert(0, directory)
            found = _try_import()
            if found:
                return found
            sys.path.remove(directory)
    raise ImportError(
        "gcvla.v1 Python stubs not found: build the gcvla_python_stubs target "
        "(part of the default build) and set GCVLA_PYTHON_STUBS=<build>/python")


policy_pb2, policy_pb2_grpc = load()
