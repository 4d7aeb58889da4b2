# pytest suite for the Python client and the PyTorch reference (parity with
# the server). Runs under Debian's /usr/bin/python3 (grpcio, torch, numpy),
# the client from the source tree, the binaries from the default build.
set(_pytest_env
  "GCVLA_SERVER_BINARY=$<TARGET_FILE:gcvla_server>;GCVLA_MODEL_BINARY=$<TARGET_FILE:gcvla-model>;GCVLA_CLIENT_BINARY=$<TARGET_FILE:gcvla_client>;PYTHONPATH=${CMAKE_SOURCE_DIR}/client/python:${CMAKE_SOURCE_DIR}/models/python;PYTHONDONTWRITEBYTECODE=1")
add_test(NAME python_client_and_parity
  COMMAND /usr/bin/python3 -m pytest -q -p no:cacheprovider
          --ignore=${CMAKE_CURRENT_SOURCE_DIR}/test_failover.py
          ${CMAKE_CURRENT_SOURCE_DIR})
set_tests_properties(python_client_and_parity PROPERTIES
  TIMEOUT 600 ENVIRONMENT "${_pytest_env}")
# Episodes across replicas (shared --state_key_file) behind nginx
# (deploy/nginx/gcvla-grpc.conf) and behind the client's round_robin, with
# one replica SIGKILLed or drained by SIGTERM under load; needs nginx
# (deploy/install-deps.sh installs nginx-light) and fails without it.
# Measured ~50-60 s on the 2-vCPU development host.
add_test(NAME python_failover
  COMMAND /usr/bin/python3 -m pytest -q -p no:cacheprovider
          ${CMAKE_CURRENT_SOURCE_DIR}/test_failover.py)
set_tests_properties(python_failover PROPERTIES
  TIMEOUT 180 ENVIRONMENT "${_pytest_env}")
# The parity suites again under each forced OpenBLAS kernel: the server and
# the reference both inherit it.
gcvla_add_kernel_reruns(python_parity
  COMMAND /usr/bin/python3 -m pytest -q -p no:cacheprovider
          ${CMAKE_CURRENT_SOURCE_DIR}/test_parity.py
          ${CMAKE_CURRENT_SOURCE_DIR}/test_export.py
  TIMEOUT 300 ENVIRONMENT "${_pytest_env}")

# The checked-in stubs (client/python/gcvla_client/_proto/) are what
# proto/gcvla/v1/policy.proto gives today; on failure it prints the diff and
# the command that regenerates them.
add_test(NAME python_stubs_match_proto
  COMMAND /usr/bin/python3 ${GCVLA_PYTHON_CLIENT_DIR}/generate_stubs.py
          --check --protoc $<TARGET_FILE:protobuf::protoc>
          --grpc_python_plugin ${GCVLA_GRPC_PYTHON_PLUGIN})
set_tests_properties(python_stubs_match_proto PROPERTIES
  TIMEOUT 60 ENVIRONMENT "PYTHONDONTWRITEBYTECODE=1")

# pip installs client/python offline into a fresh venv and runs
# examples/sim_loop.py from it against gcvla_server, outside the tree.
add_test(NAME python_client_package_installs
  COMMAND /usr/bin/python3
          ${CMAKE_CURRENT_SOURCE_DIR}/check_package_install.py
          --server_binary $<TARGET_FILE:gcvla_server>
          --expected_version ${CMAKE_PROJECT_VERSION})
set_tests_properties(python_client_package_installs PROPERTIES
  TIMEOUT 300 ENVIRONMENT "PYTHONDONTWRITEBYTECODE=1")
