include(GoogleTest)

add_subdirectory(models)
add_subdirectory(bench)
