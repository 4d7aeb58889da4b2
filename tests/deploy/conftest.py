"""The deploy suites' fixtures (the binaries and the build directory) are
gcvla_testing.fixtures' (tests/testing/). Run from ctest
(tests/deploy/CMakeLists.txt), or by hand with ctest's environment:

  GCVLA_SERVER_BINARY=build/server/gcvla_server \\
  GCVLA_CLIENT_BINARY=build/client/gcvla_client \\
  GCVLA_MODEL_BINARY=build/models/gcvla-model GCVLA_BUILD_DIR=build \\
  PYTHONPATH=tests/testing /usr/bin/python3 -m pytest -q tests/deploy
"""

from gcvla_testing.fixtures import (  # noqa: F401
    build_dir, client_binary, model_binary, server_binary)
