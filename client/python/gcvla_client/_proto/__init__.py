"""gcvla.v1 stubs (policy_pb2, policy_pb2_grpc), generated from
proto/gcvla/v1/policy.proto by client/python/generate_stubs.py and checked
in, so the package installs without the C++ build; ctest
python_stubs_match_proto fails when they no longer match the proto."""
