#include "client/action_columns.h"

#include "absl/strings/str_cat.h"

namespace gcvla::client {

std::vector<ActionColumn> PhysicalActionColumns(const v1::ActionChunk& chunk) {
  const bool named = chunk.dim_names_size() == chunk.physical_dims_size();
  std::vector<ActionColumn> columns;
  for (int i = 0; i < chunk.physical_dims_size(); ++i) {
    const uint32_t index = chunk.physical_dims(i);
    if (index >= chunk.action_dim()) continue;
    columns.push_back(
        {index, named ? chunk.dim_names(i) : absl::StrCat("dim", index)});
  }
  return columns;
}

}  // namespace gcvla::client
