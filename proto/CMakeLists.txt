# gcvla.v1 messages and gRPC stubs, generated at build time, and the short
# enum value names every client and the server share (enum_names.h).
add_library(gcvla_proto gcvla/v1/policy.proto enum_names.cc)
target_link_libraries(gcvla_proto PUBLIC protobuf::libprotobuf gRPC::grpc++
  absl::status absl::statusor absl::strings)
target_include_directories(gcvla_proto PUBLIC ${CMAKE_CURRENT_BINARY_DIR})
protobuf_generate(TARGET gcvla_proto LANGUAGE cpp
  IMPORT_DIRS ${CMAKE_CURRENT_SOURCE_DIR}
  PROTOC_OUT_DIR ${CMAKE_CURRENT_BINARY_DIR})
protobuf_generate(TARGET gcvla_proto LANGUAGE grpc
  GENERATE_EXTENSIONS .grpc.pb.h .grpc.pb.cc
  PLUGIN "protoc-gen-grpc=$<TARGET_FILE:gRPC::grpc_cpp_plugin>"
  IMPORT_DIRS ${CMAKE_CURRENT_SOURCE_DIR}
  PROTOC_OUT_DIR ${CMAKE_CURRENT_BINARY_DIR})
