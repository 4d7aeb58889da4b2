# pytest suite for the Python client and the PyTorch reference (parity with
# the server). Runs under Debian's /usr/bin/python3 (grpcio, torch, numpy);
# the binaries and the generated stubs come from the default build.
set(_pytest_env
  "GCVLA_SERVER_BINARY=$<TARGET_FILE:gcvla_server>;GCVLA_MODEL_BINARY=$<TARGET_FILE:gcvla-model>;GCVLA_PYTHON_STUBS=${GCVLA_PYTHON_STUBS_DIR};PYTHONPATH=${CMAKE_SOURCE_DIR}/client/python:${CMAKE_SOURCE_DIR}/models/python;PYTHONDONTWRITEBYTECODE=1")
add_test(NAME python_client_and_parity
  COMMAND /usr/bin/python3 -m pytest -q -p no:cacheprovider
          ${CMAKE_CURRENT_SOURCE_DIR})
set_tests_properties(python_client_and_parity PROPERTIES
  TIMEOUT 300 ENVIRONMENT "${_pytest_env}")
# The parity suites again under each forced OpenBLAS kernel: the server and
# the reference both inherit it.
gcvla_add_kernel_reruns(python_parity
  COMMAND /usr/bin/python3 -m pytest -q -p no:cacheprovider
          ${CMAKE_CURRENT_SOURCE_DIR}/test_parity.py
          ${CMAKE_CURRENT_SOURCE_DIR}/test_export.py
  TIMEOUT 300 ENVIRONMENT "${_pytest_env}")
