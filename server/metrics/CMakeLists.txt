# Metrics registry, text exposition and the HTTP side port: no torch, no
# gRPC, so its tests build in seconds.
find_package(PkgConfig REQUIRED)
pkg_check_modules(CPPHTTPLIB REQUIRED IMPORTED_TARGET cpp-httplib)

add_library(gcvla_metrics
  counter.cc
  histogram.cc
  metrics_http_server.cc
  registry.cc
  server_metrics.cc
  text_format.cc
)
target_link_libraries(gcvla_metrics PUBLIC
  absl::status absl::statusor absl::strings absl::synchronization absl::time
  PkgConfig::CPPHTTPLIB Threads::Threads)
