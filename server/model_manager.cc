#include "server/model_manager.h"

#include <utility>
#include <vector>

namespace gcvla {

ModelManager::ModelManager(const Options& options, Loader loader)
    : limits_(options.version.limits),
      table_(options.repository.default_model, options.metrics),
      lifecycle_(options, std::move(loader), &table_),
      router_(&table_, options.version.limits.max_episode_id_bytes),
      publisher_(&table_, options.metrics),
      maintenance_(
          options.repository.poll_interval,
          [this](bool retry_failed) {
            return lifecycle_.Reload(/*warm=*/true, retry_failed);
          },
          [this](absl::Time now) { lifecycle_.UnloadRetired(now); }) {}

ModelManager::~ModelManager() { Stop(); }

void ModelManager::RequestReload(ReloadDone done) {
  if (!has_repository()) {
    done(ModelLifecycle::NoRepositoryError());
    return;
  }
  maintenance_.RequestReload(std::move(done));
}

void ModelManager::Stop() {
  if (stopped_.exchange(true)) return;
  maintenance_.Stop();
  for (const std::shared_ptr<ServedVersion>& served : table_.Loaded()) {
    served->queue().Stop();
  }
}

}  // namespace gcvla
