"""The suites' fixtures are gcvla_testing.fixtures' (tests/testing/): the
binaries, the tiny package, gcvla_server and nginx subprocesses, the
reference. Run from ctest (tests/python/CMakeLists.txt, one entry per
file), or by hand with ctest's environment:

  GCVLA_SERVER_BINARY=build/server/gcvla_server \\
  GCVLA_MODEL_BINARY=build/models/gcvla-model \\
  GCVLA_CLIENT_BINARY=build/client/gcvla_client \\
  PYTHONPATH=client/python:models/python:sim:tests/testing \\
  /usr/bin/python3 -m pytest -q tests/python/test_client.py
"""

from gcvla_testing.fixtures import (  # noqa: F401
    client_binary, model_binary, pytest_terminal_summary, reference,
    server, server_binary, start_nginx, start_replicas, start_server,
    state_key_file, tiny_package, work_dir)
