# libFuzzer targets (GCVLA_FUZZERS=ON, clang; tests/sanitize/run.sh builds
# them with ASan+UBSan). Each ctest fuzz_<target> runs its target for
# GCVLA_FUZZ_SECONDS from the checked-in seeds in corpus/<target>/: a crash,
# a broken FUZZ_CHECK, a leak, a timeout (-timeout s per input) or an
# out-of-memory (-rss_limit_mb) fails it, and the input is kept in
# <build>/fuzz/artifacts/. Inputs found on the way go to <build>/fuzz/corpus/.
# ctest -L fuzz runs this folder's tests (docs/TESTING.md).
set_property(DIRECTORY APPEND PROPERTY LABELS fuzz)
set(GCVLA_FUZZ_SECONDS 60 CACHE STRING "Seconds each fuzz_<target> ctest fuzzes")

set(_fuzz_work ${CMAKE_CURRENT_BINARY_DIR})
set(_fuzz_seeds ${CMAKE_CURRENT_SOURCE_DIR}/corpus)

# target -> libraries, largest input (bytes)
set(_fuzz_targets act_request episode_state image config manifest safetensors
  settings_files openpi_observation)
set(_fuzz_libs_act_request gcvla_server_core)
set(_fuzz_libs_episode_state gcvla_server_core OpenSSL::Crypto)
set(_fuzz_libs_image gcvla_server_core)
set(_fuzz_libs_config gcvla_package)
set(_fuzz_libs_manifest gcvla_package)
set(_fuzz_libs_safetensors gcvla_package)
set(_fuzz_libs_settings_files gcvla_serving)
set(_fuzz_libs_openpi_observation gcvla_openpi_codec gcvla_server_core)
set(_fuzz_max_len_act_request 65536)
set(_fuzz_max_len_episode_state 1024)
set(_fuzz_max_len_image 65536)
set(_fuzz_max_len_config 16384)
set(_fuzz_max_len_manifest 4096)
set(_fuzz_max_len_safetensors 8192)
set(_fuzz_max_len_settings_files 4096)
set(_fuzz_max_len_openpi_observation 65536)

foreach(target ${_fuzz_targets})
  add_executable(${target}_fuzz ${target}_fuzz.cc)
  target_link_libraries(${target}_fuzz PRIVATE ${_fuzz_libs_${target}})
  target_compile_definitions(${target}_fuzz PRIVATE
    GCVLA_SOURCE_DIR="${CMAKE_SOURCE_DIR}")
  target_link_options(${target}_fuzz PRIVATE -fsanitize=fuzzer)
  file(MAKE_DIRECTORY ${_fuzz_work}/corpus/${target} ${_fuzz_work}/artifacts)
  add_test(NAME fuzz_${target}
    COMMAND $<TARGET_FILE:${target}_fuzz>
      -max_total_time=${GCVLA_FUZZ_SECONDS} -timeout=10 -rss_limit_mb=2048
      -max_len=${_fuzz_max_len_${target}} -print_final_stats=1
      -artifact_prefix=${_fuzz_work}/artifacts/${target}-
      ${_fuzz_work}/corpus/${target} ${_fuzz_seeds}/${target})
  math(EXPR _fuzz_timeout "${GCVLA_FUZZ_SECONDS} + 120")
  set_tests_properties(fuzz_${target} PROPERTIES
    TIMEOUT ${_fuzz_timeout})
endforeach()

# The seeds: `make_fuzz_seeds tests/fuzz/corpus` rewrites them; ctest
# fuzz_seeds_current fails when the checked-in ones differ from what the
# writers give today (a format changed: regenerate and commit).
add_executable(make_fuzz_seeds make_seeds.cc)
target_link_libraries(make_fuzz_seeds PRIVATE gcvla_server_core
  gcvla_openpi_codec ${OpenCV_LIBS})
target_compile_definitions(make_fuzz_seeds PRIVATE
  GCVLA_SOURCE_DIR="${CMAKE_SOURCE_DIR}")
add_test(NAME fuzz_seeds_current
  COMMAND ${CMAKE_CURRENT_SOURCE_DIR}/check_seeds.sh
    $<TARGET_FILE:make_fuzz_seeds> ${_fuzz_seeds} ${_fuzz_work}/fresh_seeds)
set_tests_properties(fuzz_seeds_current PROPERTIES TIMEOUT 60)
