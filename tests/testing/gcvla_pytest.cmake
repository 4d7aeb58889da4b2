# gcvla_add_pytest(NAME FILE TIMEOUT seconds LABELS folder...): one ctest
# entry for one pytest file, labelled `python` and the folder whose code it
# tests, run under Debian's /usr/bin/python3 (grpcio, torch, numpy, pytest)
# with GCVLA_PYTEST_ENVIRONMENT: the packages from the source tree and the
# test helpers (tests/testing/gcvla_testing) on PYTHONPATH, the binaries and
# the build directory of this build. check_package_install.py runs suites
# with the packages installed instead.
set(GCVLA_PYTEST_ENVIRONMENT
  "GCVLA_SERVER_BINARY=$<TARGET_FILE:gcvla_server>"
  "GCVLA_MODEL_BINARY=$<TARGET_FILE:gcvla-model>"
  "GCVLA_CLIENT_BINARY=$<TARGET_FILE:gcvla_client>"
  "GCVLA_BUILD_DIR=${CMAKE_BINARY_DIR}"
  "PYTHONPATH=${CMAKE_SOURCE_DIR}/client/python:${CMAKE_SOURCE_DIR}/models/python:${CMAKE_SOURCE_DIR}/sim:${CMAKE_SOURCE_DIR}/tests/testing"
  "PYTHONDONTWRITEBYTECODE=1")
set(GCVLA_PYTEST_COMMAND /usr/bin/python3 -m pytest -q -p no:cacheprovider)

# TIMEOUT is a hang guard, not a time budget: at least
# GCVLA_PYTEST_MIN_TIMEOUT, since a file that takes 7 s here took 90 s at a
# load average of 14 (docs/TESTING.md, "Tests wait on events, not on time").
# PYTHONPATH dir...: more directories ahead of the packages' (a compiled
# module's build directory).
set(GCVLA_PYTEST_MIN_TIMEOUT 300)
function(gcvla_add_pytest name file)
  cmake_parse_arguments(ARG "" "TIMEOUT" "LABELS;PYTHONPATH" ${ARGN})
  if(NOT ARG_TIMEOUT OR ARG_TIMEOUT LESS GCVLA_PYTEST_MIN_TIMEOUT)
    set(ARG_TIMEOUT ${GCVLA_PYTEST_MIN_TIMEOUT})
  endif()
  add_test(NAME ${name}
    COMMAND ${GCVLA_PYTEST_COMMAND} ${CMAKE_CURRENT_SOURCE_DIR}/${file})
  set(environment "${GCVLA_PYTEST_ENVIRONMENT}")
  if(ARG_PYTHONPATH)
    string(JOIN ":" extra ${ARG_PYTHONPATH})
    list(TRANSFORM environment REPLACE "^PYTHONPATH=" "PYTHONPATH=${extra}:")
  endif()
  set_tests_properties(${name} PROPERTIES
    TIMEOUT ${ARG_TIMEOUT} LABELS "python;${ARG_LABELS}"
    ENVIRONMENT "${environment}")
endfunction()
