#ifndef GCVLA_CLIENT_ACTION_COLUMNS_H_
#define GCVLA_CLIENT_ACTION_COLUMNS_H_

// The physical columns of an ActionChunk's transport rows, with their names;
// shared by the JSON view and the CLI summary so both name a dim alike.
// Stateless; safe from any thread.

#include <cstdint>
#include <string>
#include <vector>

#include "gcvla/v1/policy.pb.h"

namespace gcvla::client {

struct ActionColumn {
  uint32_t index = 0;  // column in the action_dim-wide row
  std::string name;    // dim_names entry, or "dim<index>"
};

// In physical_dims order, leaving out any index >= action_dim. Names are
// "dim<index>" when dim_names and physical_dims differ in length.
std::vector<ActionColumn> PhysicalActionColumns(const v1::ActionChunk& chunk);

}  // namespace gcvla::client

#endif  // GCVLA_CLIENT_ACTION_COLUMNS_H_
