// IsaPeak: the FLOP ceiling of one core from its instruction set, beside
// the measured probes (tests/bench/sgemm_probe.h): clock x FLOP per cycle
// of the widest fp32 FMA (AVX-512F: 16 lanes, AVX2+FMA: 8) and of the bf16
// dot product (AVX512_BF16 VDPBF16PS: 16 lanes x 2 products), each x 2 for
// the multiply and the add, x kFmaPipes issue ports. The features come from
// cpuid; the clock is measured (a dependent imul chain: 3 cycles per imul
// on every x86 core since Sandy Bridge and Zen 1), since a VM's
// /proc/cpuinfo reports the nominal clock, not the boosted one the core
// runs at. Header-only; call on the benchmark's thread.
#ifndef GCVLA_TESTS_BENCH_ISA_PEAK_H_
#define GCVLA_TESTS_BENCH_ISA_PEAK_H_

#include <cpuid.h>

#include <algorithm>
#include <chrono>
#include <cstdint>
#include <string>

namespace gcvla {

// FMA issue ports per core assumed: two on the AVX-512 server cores
// (Skylake-SP Gold/Platinum and later, Zen 5); cpuid does not report it.
inline constexpr int kFmaPipes = 2;

struct IsaPeak {
  std::string widest_fp32_fma;  // "avx512f", "avx2_fma" or "sse"
  bool avx512_bf16 = false;
  double clock_ghz = 0;         // measured
  int fp32_flop_per_cycle = 0;  // per core
  int bf16_flop_per_cycle = 0;  // per core; 0 without AVX512_BF16
  double fp32_peak_gflops = 0;  // one core
  double bf16_peak_gflops = 0;  // one core
};

// Cycles per second from a chain of dependent 64-bit multiplies.
inline double MeasureClockGhz() {
  constexpr int64_t kIterations = 1'000'000;
  double best_ghz = 0;
  for (int run = 0; run < 50; ++run) {  // short runs: the best one ran alone
    uint64_t x = 3;
    const auto start = std::chrono::steady_clock::now();
    for (int64_t i = 0; i < kIterations; ++i) {
      // Four dependent imuls (12 cycles); the loop counter runs beside them.
      asm volatile(
          "imul %0, %0\n\t"
          "imul %0, %0\n\t"
          "imul %0, %0\n\t"
          "imul %0, %0\n\t"
          : "+r"(x));
    }
    const std::chrono::duration<double> took =
        std::chrono::steady_clock::now() - start;
    best_ghz = std::max(best_ghz, 12.0 * kIterations / took.count() * 1e-9);
  }
  return best_ghz;
}

inline IsaPeak MeasureIsaPeak() {
  IsaPeak peak;
  unsigned a = 0, b = 0, c = 0, d = 0;
  bool fma = false, avx2 = false, avx512f = false;
  if (__get_cpuid(1, &a, &b, &c, &d)) fma = (c >> 12) & 1;
  if (__get_cpuid_count(7, 0, &a, &b, &c, &d)) {
    avx2 = (b >> 5) & 1;
    avx512f = (b >> 16) & 1;
  }
  if (__get_cpuid_count(7, 1, &a, &b, &c, &d)) peak.avx512_bf16 = (a >> 5) & 1;
  const int fp32_lanes = avx512f ? 16 : (avx2 && fma) ? 8 : 4;
  peak.widest_fp32_fma = avx512f         ? "avx512f"
                         : (avx2 && fma) ? "avx2_fma"
                                         : "sse";
  peak.fp32_flop_per_cycle = fp32_lanes * 2 * kFmaPipes;
  peak.bf16_flop_per_cycle = peak.avx512_bf16 ? 16 * 2 * 2 * kFmaPipes : 0;
  peak.clock_ghz = MeasureClockGhz();
  peak.fp32_peak_gflops = peak.clock_ghz * peak.fp32_flop_per_cycle;
  peak.bf16_peak_gflops = peak.clock_ghz * peak.bf16_flop_per_cycle;
  return peak;
}

}  // namespace gcvla

#endif  // GCVLA_TESTS_BENCH_ISA_PEAK_H_
