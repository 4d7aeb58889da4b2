# The generic metrics library (gcvla::metrics): counters, gauges, histograms,
# their families and registry, the Prometheus text exposition and the HTTP
# side port. Knows nothing of gRPC, torch or the server, so its tests build in
# seconds.
find_package(PkgConfig REQUIRED)
pkg_check_modules(CPPHTTPLIB REQUIRED IMPORTED_TARGET cpp-httplib)

add_library(gcvla_metrics
  counter.cc
  histogram.cc
  metrics_http_server.cc
  registry.cc
  text_format.cc
)
target_link_libraries(gcvla_metrics PUBLIC
  absl::status absl::statusor absl::strings absl::synchronization absl::time
  PkgConfig::CPPHTTPLIB Threads::Threads)
