# The Python client builds nothing here: its gcvla.v1 stubs are checked in
# (gcvla_client/_proto/, written by generate_stubs.py) so that
# `pip install ./client/python` needs no C++ build. This finds the tools
# ctest python_stubs_match_proto (tests/python/) regenerates them with: the
# system protoc and gRPC's Python plugin, because the protoc bundled in
# Debian's python3-grpc-tools (3.5.1) refuses proto3 `optional`.
find_program(GCVLA_GRPC_PYTHON_PLUGIN grpc_python_plugin)
set(GCVLA_PYTHON_CLIENT_DIR ${CMAKE_CURRENT_SOURCE_DIR} CACHE INTERNAL
    "The pip-installable Python client (pyproject.toml)")
