// Collectable: what a Registry holds for each family, so that families of
// different metric types can be collected alike. Implementations must be
// safe to Collect() from any thread while their metrics are being updated.
#ifndef GCVLA_METRICS_COLLECTABLE_H_
#define GCVLA_METRICS_COLLECTABLE_H_

#include "metrics/snapshot.h"

namespace gcvla {
namespace metrics {

class Collectable {
 public:
  virtual ~Collectable() = default;
  virtual FamilySnapshot Collect() const = 0;
};

}  // namespace metrics
}  // namespace gcvla

#endif  // GCVLA_METRICS_COLLECTABLE_H_
