include(GoogleTest)

add_subdirectory(models)
add_subdirectory(scheduler)
add_subdirectory(server)
add_subdirectory(bench)
add_subdirectory(client)
