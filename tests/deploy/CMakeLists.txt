# deploy/docker and deploy/k8s against the binaries this build made
# (test_manifests.py, test_manifests_live.py, test_image_stage.py), under
# Debian's /usr/bin/python3 with PyYAML and grpcio; nothing here compiles.
set(_deploy_binaries
  --server $<TARGET_FILE:gcvla_server> --client $<TARGET_FILE:gcvla_client>)
set(_deploy_env "PYTHONDONTWRITEBYTECODE=1")

# Every manifest parses; flags, ConfigMap keys, ports, probes, Secret
# mounts, selectors, HPA/PDB/PodMonitor and the Dockerfile agree.
add_test(NAME deploy_manifests
  COMMAND /usr/bin/python3 ${CMAKE_CURRENT_SOURCE_DIR}/test_manifests.py
          static ${_deploy_binaries})
# The real server started with each rendered Deployment's arguments (and
# the Dockerfile's): probes, scrape, HEALTHCHECK, SIGTERM, placeholders.
add_test(NAME deploy_manifests_live
  COMMAND /usr/bin/python3 ${CMAKE_CURRENT_SOURCE_DIR}/test_manifests_live.py
          ${_deploy_binaries} --model_tool $<TARGET_FILE:gcvla-model>)
# The hand-resolved kustomizations equal kubectl kustomize / kustomize
# build; skipped where neither is installed.
add_test(NAME deploy_kustomize_matches
  COMMAND /usr/bin/python3 ${CMAKE_CURRENT_SOURCE_DIR}/test_manifests.py kustomize)
# deploy/docker/build.sh --no-build on this build directory: what the
# image's runtime stage receives.
add_test(NAME deploy_image_stage
  COMMAND /usr/bin/python3 ${CMAKE_CURRENT_SOURCE_DIR}/test_image_stage.py
          --build_dir ${CMAKE_BINARY_DIR} ${_deploy_binaries}
          --model_tool $<TARGET_FILE:gcvla-model>)

set_tests_properties(deploy_manifests deploy_kustomize_matches PROPERTIES
  TIMEOUT 60 LABELS deploy ENVIRONMENT "${_deploy_env}")
set_tests_properties(deploy_kustomize_matches PROPERTIES SKIP_RETURN_CODE 77)
set_tests_properties(deploy_manifests_live deploy_image_stage PROPERTIES
  TIMEOUT 300 LABELS deploy ENVIRONMENT "${_deploy_env}")
