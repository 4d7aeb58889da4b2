# Python stubs for gcvla.v1 (policy_pb2.py, policy_pb2_grpc.py), generated
# into ${CMAKE_BINARY_DIR}/python/gcvla/v1/ by the default build; never
# committed. The system protoc is used with gRPC's Python plugin: the protoc
# bundled in Debian's python3-grpc-tools (3.5.1) refuses proto3 `optional`
# (ActOptions.seed). Without the plugin, `python3 -m grpc_tools.protoc` is
# the fallback (fine with a grpcio-tools built on protobuf >= 3.15).
set(GCVLA_PYTHON_STUBS_DIR ${CMAKE_BINARY_DIR}/python CACHE INTERNAL
    "Folder to put on sys.path for the gcvla.v1 Python stubs")
set(_proto_dir ${CMAKE_SOURCE_DIR}/proto)
set(_proto ${_proto_dir}/gcvla/v1/policy.proto)
set(_out ${GCVLA_PYTHON_STUBS_DIR}/gcvla/v1)
find_program(GCVLA_GRPC_PYTHON_PLUGIN grpc_python_plugin)
find_program(GCVLA_PYTHON3 python3 PATHS /usr/bin NO_DEFAULT_PATH)
if(GCVLA_GRPC_PYTHON_PLUGIN)
  set(_protoc_cmd $<TARGET_FILE:protobuf::protoc>
      --plugin=protoc-gen-grpc_python=${GCVLA_GRPC_PYTHON_PLUGIN})
else()
  set(_protoc_cmd ${GCVLA_PYTHON3} -m grpc_tools.protoc)
endif()
add_custom_command(
  OUTPUT ${_out}/policy_pb2.py ${_out}/policy_pb2_grpc.py
  COMMAND ${CMAKE_COMMAND} -E make_directory ${_out}
  COMMAND ${_protoc_cmd} -I${_proto_dir}
          --python_out=${GCVLA_PYTHON_STUBS_DIR}
          --grpc_python_out=${GCVLA_PYTHON_STUBS_DIR} ${_proto}
  DEPENDS ${_proto}
  COMMENT "Generating gcvla.v1 Python stubs in ${_out}"
  VERBATIM)
add_custom_target(gcvla_python_stubs ALL
  DEPENDS ${_out}/policy_pb2.py ${_out}/policy_pb2_grpc.py)
