# Tests for models/.
# ctest -L models runs this folder's tests (docs/TESTING.md).
set_property(DIRECTORY APPEND PROPERTY LABELS models)

# Package layer: safetensors, manifest, config (torch-free).
foreach(test_name package_test config_test package_files_test
    half_float_package_test)
  add_executable(${test_name} ${test_name}.cc)
  target_link_libraries(${test_name} PRIVATE
    gcvla_package GTest::gtest_main GTest::gmock)
  # Tests read the shipped configs from the source tree.
  target_compile_definitions(${test_name} PRIVATE
    GCVLA_SOURCE_DIR="${CMAKE_SOURCE_DIR}")
  gtest_discover_tests(${test_name})
endforeach()

if(NOT GCVLA_WITH_TORCH)
  return()
endif()

# The libtorch modules and PolicyModel (tiny package generated per binary).
add_library(gcvla_model_test_util STATIC policy_test_util.cc)
target_link_libraries(gcvla_model_test_util PUBLIC gcvla_model GTest::gtest)
target_compile_definitions(gcvla_model_test_util PRIVATE
  GCVLA_SOURCE_DIR="${CMAKE_SOURCE_DIR}")

foreach(test_name policy_model_test gcvla_policy_test precision_test)
  add_executable(${test_name} ${test_name}.cc)
  target_link_libraries(${test_name} PRIVATE
    gcvla_model_test_util GTest::gtest_main GTest::gmock)
  gtest_discover_tests(${test_name})
  gcvla_add_kernel_reruns(${test_name}
    COMMAND $<TARGET_FILE:${test_name}> TIMEOUT 300)
endforeach()

# bf16 matmuls on another oneDNN kernel: AVX512_CORE (bf16 emulated by
# its fp32 gemm) keeps the bound; below AVX-512 oneDNN has no bf16 matmul
# at all and the load must refuse bf16 (docs/MODELS.md "Precision").
add_test(NAME precision_test@onednn_avx512_core
  COMMAND $<TARGET_FILE:precision_test>)
set_tests_properties(precision_test@onednn_avx512_core PROPERTIES
  ENVIRONMENT "ONEDNN_MAX_CPU_ISA=AVX512_CORE" TIMEOUT 300)
add_test(NAME precision_test@onednn_avx2
  COMMAND $<TARGET_FILE:precision_test>
          --gtest_filter=PrecisionTest.Bf16LoadsOrIsRefusedNamingFp32)
set_tests_properties(precision_test@onednn_avx2 PROPERTIES
  ENVIRONMENT "ONEDNN_MAX_CPU_ISA=AVX2;GCVLA_EXPECT_BF16_REFUSED=1"
  TIMEOUT 300)

add_executable(allocator_tuning_test allocator_tuning_test.cc)
target_link_libraries(allocator_tuning_test PRIVATE gcvla_model GTest::gtest_main)
gtest_discover_tests(allocator_tuning_test)

add_executable(compute_threads_test compute_threads_test.cc)
target_link_libraries(compute_threads_test PRIVATE gcvla_model GTest::gtest_main)
gtest_discover_tests(compute_threads_test)

# CountRequestFlops against a walk of the real modules' GEMM shapes.
add_executable(model_flops_test model_flops_test.cc)
target_link_libraries(model_flops_test PRIVATE gcvla_model GTest::gtest_main)
target_compile_definitions(model_flops_test PRIVATE
  GCVLA_SOURCE_DIR="${CMAKE_SOURCE_DIR}")
gtest_discover_tests(model_flops_test)

# ModelConfig::ParameterCount (the loader's check before it builds modules)
# against the real module tree.
add_executable(parameter_count_test parameter_count_test.cc)
target_link_libraries(parameter_count_test PRIVATE gcvla_model GTest::gtest_main)
target_compile_definitions(parameter_count_test PRIVATE
  GCVLA_SOURCE_DIR="${CMAKE_SOURCE_DIR}")
gtest_discover_tests(parameter_count_test)

# OneDnnMatmul and ApplyLinear's fp32 kernel choice (models/nn/fp32_matmul.h);
# @onednn_avx2: oneDNN capped below AVX-512, where kAuto must pick OpenBLAS.
add_executable(onednn_matmul_test onednn_matmul_test.cc)
# OpenMP: the test reads the OpenMP thread count oneDNN runs with.
find_package(OpenMP REQUIRED COMPONENTS CXX)
target_link_libraries(onednn_matmul_test PRIVATE
  gcvla_model GTest::gtest_main OpenMP::OpenMP_CXX)
gtest_discover_tests(onednn_matmul_test)
gcvla_add_kernel_reruns(onednn_matmul_test
  COMMAND $<TARGET_FILE:onednn_matmul_test> TIMEOUT 120)
add_test(NAME onednn_matmul_test@onednn_avx2
  COMMAND $<TARGET_FILE:onednn_matmul_test>)
set_tests_properties(onednn_matmul_test@onednn_avx2 PROPERTIES
  ENVIRONMENT "ONEDNN_MAX_CPU_ISA=AVX2;GCVLA_EXPECT_FP32_MATMUL=openblas"
  TIMEOUT 120)

# The attention kernels: SplitHeads/MergeHeads against torch's ops bit for
# bit, OneDnnAttention against the exact value within its derived bound;
# @onednn_avx2: oneDNN capped below AVX-512 (fp32 only, torch's attention).
foreach(test_name heads_layout_test onednn_attention_test)
  add_executable(${test_name} ${test_name}.cc)
  target_link_libraries(${test_name} PRIVATE gcvla_model GTest::gtest_main)
  gtest_discover_tests(${test_name})
endforeach()
add_test(NAME onednn_attention_test@onednn_avx2
  COMMAND $<TARGET_FILE:onednn_attention_test>)
set_tests_properties(onednn_attention_test@onednn_avx2 PROPERTIES
  ENVIRONMENT "ONEDNN_MAX_CPU_ISA=AVX2" TIMEOUT 120)
