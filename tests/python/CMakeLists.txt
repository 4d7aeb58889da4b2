# The pytest suites, one ctest entry per file (gcvla_add_pytest,
# tests/testing/gcvla_pytest.cmake), labelled `python` and the folder whose
# code the file tests. TIMEOUT is a hang guard: gcvla_add_pytest raises it
# to at least 300 s; an entry names more where its runs are long
# (docs/TESTING.md has the times measured).
include(${CMAKE_SOURCE_DIR}/tests/testing/gcvla_pytest.cmake)

# client/python: the Python client against the tiny gcvla_server.
gcvla_add_pytest(python_client test_client.py TIMEOUT 90 LABELS client)
gcvla_add_pytest(python_secure_client test_secure_client.py
  TIMEOUT 60 LABELS client)
# RealTimeChunkExecutor on fakes (injected clock, gated answers): request
# starts, snapshots, the switch index, the delay tracker, stalls, blending.
gcvla_add_pytest(python_realtime_executor test_realtime_executor.py
  TIMEOUT 60 LABELS client)
# The rtc option and RtcDiagnostics through the real gcvla_server, and the
# executor over unary and stream calls, deterministic and in real time.
gcvla_add_pytest(python_rtc_client test_rtc_client.py
  TIMEOUT 120 LABELS client)
# Retry classification and address parsing against tests/golden/, which
# the C++ client_test reads too.
gcvla_add_pytest(python_golden_client_rules test_golden_client_rules.py
  TIMEOUT 60 LABELS client)
# The CLI's enum names equal the Python client's and the reference's.
gcvla_add_pytest(python_enum_names test_enum_names.py
  TIMEOUT 60 LABELS client)
# Episodes across replicas (shared --state_key_file) behind nginx
# (deploy/nginx/gcvla-grpc.conf) and behind the client's round_robin, with
# one replica SIGKILLed or drained by SIGTERM under load; needs nginx
# (deploy/install-deps.sh installs nginx-light) and fails without it.
gcvla_add_pytest(python_failover test_failover.py TIMEOUT 330 LABELS client)

# models/python: the PyTorch reference, its packages, the rollout reader and
# the Stage-4 trainer.
gcvla_add_pytest(python_parity test_parity.py TIMEOUT 90 LABELS models)
gcvla_add_pytest(python_export test_export.py TIMEOUT 120 LABELS models)
# --precision bf16 against the fp32 reference within the derived bound;
# bf16 packages from gcvla_ref and from gcvla-model convert.
gcvla_add_pytest(python_precision test_precision.py TIMEOUT 300
  LABELS models)
gcvla_add_pytest(python_config_conventions test_config_conventions.py
  TIMEOUT 60 LABELS models)
# The reader against tests/golden/rollout_log*, which the C++ writer's
# rollout_log_test reads too.
gcvla_add_pytest(python_golden_rollout_log test_golden_rollout_log.py
  TIMEOUT 60 LABELS models)
gcvla_add_pytest(python_stage4 test_stage4.py TIMEOUT 120 LABELS models)
# config.json's gcrf.trained: both loaders, and an untrained GCRF served off
# unless a request names its mode.
gcvla_add_pytest(python_gcrf_trained test_gcrf_trained.py
  TIMEOUT 120 LABELS models)
# Real-time chunking in the reference alone: its config section, weights,
# per-token flow time, the three modes.
gcvla_add_pytest(python_rtc_reference test_rtc_reference.py
  TIMEOUT 120 LABELS models)

# server/ through the Python client: the Stage-4 rollout log a collecting
# server writes, and the model repository (several models, hot reload).
gcvla_add_pytest(python_rollouts test_rollouts.py TIMEOUT 60 LABELS server)
gcvla_add_pytest(python_model_repository test_model_repository.py
  TIMEOUT 120 LABELS server)
# Real-time chunking through the real binary: every bad input, prefix mode
# on trained and untrained packages, states carrying the previous chunk.
gcvla_add_pytest(python_rtc test_rtc.py TIMEOUT 120 LABELS server)
# openpi's websocket protocol (--openpi_listen, issue #31) through a client
# written from its description (gcvla_testing/openpi_ws.py): episodes,
# mappings, actions equal to gRPC's, batching; every bad input; keys, wss.
gcvla_add_pytest(python_openpi test_openpi.py TIMEOUT 300
  LABELS server openpi)
gcvla_add_pytest(python_openpi_errors test_openpi_errors.py TIMEOUT 300
  LABELS server openpi)
gcvla_add_pytest(python_openpi_security test_openpi_security.py
  TIMEOUT 300 LABELS server openpi)

# sim/: the simulator, the eval harness against the server, the training
# recipe.
gcvla_add_pytest(python_sim test_sim.py TIMEOUT 90 LABELS sim)
# The real-time chunking evaluation's modes and statistics, on fakes.
gcvla_add_pytest(python_rtc_eval test_rtc_eval.py TIMEOUT 60 LABELS sim)
gcvla_add_pytest(python_train_recipe test_train_recipe.py
  TIMEOUT 300 LABELS sim)
# The MuJoCo world through its compiled module (sim/mujoco): physics,
# cameras, determinism, the expert's rate, the eval in it.
if(TARGET gcvla_mujoco)
  gcvla_add_pytest(python_mujoco_world test_mujoco_world.py
    TIMEOUT 300 LABELS sim PYTHONPATH $<TARGET_FILE_DIR:gcvla_mujoco>)
endif()

# The parity suites again under each forced OpenBLAS kernel: the server and
# the reference both inherit it.
gcvla_add_kernel_reruns(python_parity
  COMMAND ${GCVLA_PYTEST_COMMAND}
          ${CMAKE_CURRENT_SOURCE_DIR}/test_parity.py
          ${CMAKE_CURRENT_SOURCE_DIR}/test_export.py
  TIMEOUT 300 ENVIRONMENT "${GCVLA_PYTEST_ENVIRONMENT}" LABELS python models)

# The checked-in stubs (client/python/gcvla_client/_proto/) are what
# proto/gcvla/v1/policy.proto gives today; on failure it prints the diff and
# the command that regenerates them.
add_test(NAME python_stubs_match_proto
  COMMAND /usr/bin/python3 ${GCVLA_PYTHON_CLIENT_DIR}/generate_stubs.py
          --check --protoc $<TARGET_FILE:protobuf::protoc>
          --grpc_python_plugin ${GCVLA_GRPC_PYTHON_PLUGIN})
set_tests_properties(python_stubs_match_proto PROPERTIES
  TIMEOUT 60 LABELS "python;client" ENVIRONMENT "PYTHONDONTWRITEBYTECODE=1")

# pip installs client/python, models/python and sim offline into a fresh
# venv and runs, outside the tree and from the installed packages only,
# examples/sim_loop.py against gcvla_server, the gcvla-eval console script
# and Python suites of each package.
add_test(NAME python_packages_install
  COMMAND /usr/bin/python3
          ${CMAKE_CURRENT_SOURCE_DIR}/check_package_install.py
          --expected_version ${CMAKE_PROJECT_VERSION})
set(package_install_environment "${GCVLA_PYTEST_ENVIRONMENT}")
if(TARGET gcvla_mujoco)
  # The MuJoCo world is a compiled module, not part of a pip package: its
  # suite finds it where the build put it, as python_mujoco_world does.
  list(APPEND package_install_environment
       "GCVLA_MUJOCO_MODULE_DIR=$<TARGET_FILE_DIR:gcvla_mujoco>")
endif()
set_tests_properties(python_packages_install PROPERTIES
  TIMEOUT 600 LABELS "python;client;models;sim"
  ENVIRONMENT "${package_install_environment}")
