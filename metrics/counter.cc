#include "metrics/counter.h"

namespace gcvla {
namespace metrics {

void Counter::Increment(double delta) {
  if (delta >= 0.0) value_.Add(delta);
}

void Counter::CollectInto(SeriesSnapshot* series) const {
  series->value = Value();
}

}  // namespace metrics
}  // namespace gcvla
