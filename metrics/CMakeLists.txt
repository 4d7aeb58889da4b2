# The generic metrics library (gcvla::metrics): counters, gauges, histograms,
# their families and registry, the Prometheus text exposition and the HTTP
# side port (on GNU libmicrohttpd). Knows nothing of gRPC, torch or the
# server, so its tests build in seconds.
find_package(PkgConfig REQUIRED)
pkg_check_modules(MICROHTTPD REQUIRED IMPORTED_TARGET libmicrohttpd)

add_library(gcvla_metrics
  counter.cc
  histogram.cc
  metrics_http_server.cc
  registry.cc
  text_format.cc
)
target_link_libraries(gcvla_metrics PUBLIC
  absl::status absl::statusor absl::strings absl::synchronization absl::time
  Threads::Threads
  PRIVATE PkgConfig::MICROHTTPD)
