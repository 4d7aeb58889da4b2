# deploy/docker and deploy/k8s against the binaries this build made: one
# pytest file per ctest entry (gcvla_add_pytest, tests/testing/
# gcvla_pytest.cmake), labelled `python` and `deploy`; Debian's
# /usr/bin/python3 with PyYAML and grpcio; nothing here compiles.
include(${CMAKE_SOURCE_DIR}/tests/testing/gcvla_pytest.cmake)

# Every manifest parses; flags, ConfigMap keys, ports, probes, Secret
# mounts, selectors, HPA/PDB/PodMonitor and the Dockerfile agree.
gcvla_add_pytest(deploy_manifests test_manifests.py TIMEOUT 60 LABELS deploy)
# The real server started with each rendered Deployment's arguments (and
# the Dockerfile's): probes, scrape, HEALTHCHECK, SIGTERM, placeholders.
gcvla_add_pytest(deploy_manifests_live test_manifests_live.py
  TIMEOUT 240 LABELS deploy)
# The hand-resolved kustomizations equal kubectl kustomize / kustomize
# build; reported skipped where neither is installed (its one test skips).
gcvla_add_pytest(deploy_kustomize_matches test_kustomize_matches.py
  TIMEOUT 60 LABELS deploy)
set_tests_properties(deploy_kustomize_matches PROPERTIES
  SKIP_REGULAR_EXPRESSION "1 skipped")
# deploy/docker/build.sh --no-build on this build directory: what the
# image's runtime stage receives.
gcvla_add_pytest(deploy_image_stage test_image_stage.py
  TIMEOUT 300 LABELS deploy)
# The hardening (#28 item 7): the systemd unit's sandbox scored by
# systemd-analyze security, the NetworkPolicy, the digest pins, nginx's
# limits against the server's defaults (needs nginx and systemd-analyze).
gcvla_add_pytest(deploy_hardening test_hardening.py TIMEOUT 120 LABELS deploy)
