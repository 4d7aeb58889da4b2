// PolicyService: the gcvla.v1.PolicyService callback implementation.
// Handlers route each request to a model version (ModelManager::Route),
// decode and validate it with that version's decoder on the gRPC thread
// that delivered the call, schedule an ActTask on that version's scheduler
// and return at once; the model worker that runs the
// batch fills the response and Finish()es the reactor. Holds no per-episode
// memory: everything an episode carries is in its EpisodeState. With
// Parts::auth_tokens, each call is authenticated before anything else
// (bearer token, roles: server/auth_tokens.h).
// Every answer is counted in ServerMetrics before the client sees it; errors
// other than cancellations are logged to stderr with episode id and step
// (both escaped, the id and the message cut to a bound: server/log_text.h),
// at most Options::error_log_lines_per_second of them and
// error_log_bytes_per_second of their bytes, and of those at most
// error_log_lines_per_second_per_peer from any one peer (a token's tenant,
// else a client address: PeerLogRateLimiter), so one client's junk cannot
// silence the log for the others. ReportOutcome is rate-bounded per
// tenant (OutcomeAdmission) and refused for an episode only other tenants
// ran here (EpisodeOwners, fed by every step served). Its reactors are private
// nested classes. Thread-safety: all methods may be called concurrently by
// gRPC threads; BeginDrain() from any thread.
#ifndef GCVLA_SERVER_POLICY_SERVICE_H_
#define GCVLA_SERVER_POLICY_SERVICE_H_

#include <grpcpp/grpcpp.h>

#include <atomic>
#include <functional>
#include <memory>
#include <string>

#include "gcvla/v1/policy.grpc.pb.h"
#include "models/policy_model.h"
#include "server/act_task.h"
#include "server/auth_tokens.h"
#include "server/episode_owners.h"
#include "server/model_manager.h"
#include "server/outcome_admission.h"
#include "server/peer_log_rate_limiter.h"
#include "server/request_decoder.h"
#include "server/rollout_log.h"
#include "server/server_metrics.h"

namespace gcvla {

class PolicyService final : public v1::PolicyService::CallbackService {
 public:
  // What gcvla_server's service flags set.
  struct Options {
    // One stderr line per answered request, successful ones included. Off,
    // only errors are logged.
    bool access_log = false;
    // At most about this many error lines (every non-OK code except
    // CANCELLED) per wall-clock second; the rest are only counted in
    // gcvla_requests_total. 0 or less logs no errors.
    int error_log_lines_per_second = 20;
    // ... and at most about this many bytes of them per second (a line
    // is under 2 KiB: ids and messages are cut). 0 or less logs no errors.
    int64_t error_log_bytes_per_second = 8 << 10;
    // ... of which one peer (the tenant of a token, server/auth_tokens.h;
    // without a known token, one client IP address) gets at most this many
    // lines and bytes per second. 0 or less logs no errors.
    int error_log_lines_per_second_per_peer = 5;
    int64_t error_log_bytes_per_second_per_peer = 2 << 10;
    // ReportOutcome's rate bound per tenant (OutcomeAdmission).
    OutcomeAdmission::Options outcomes;
    // (tenant, episode id) pairs remembered to refuse a ReportOutcome for
    // an episode only other tenants ran (EpisodeOwners); about 300 bytes
    // each at most.
    int max_remembered_episodes = 16384;
    // A StreamActions stream waiting this long for its client's next
    // message is closed, DEADLINE_EXCEEDED "stream idle timeout: ..." (and
    // counted in gcvla_stream_idle_closes_total): an idle stream holds a
    // stream slot of its connection. 0: never. At least 0.
    int64_t stream_idle_timeout_ms = 60 * 1000;

    // INVALID_ARGUMENT naming the first field out of range.
    absl::Status Validate() const;
  };

  // What the service works with; none owned, all must outlive it.
  struct Parts {
    ModelManager* models = nullptr;    // required
    ServerMetrics* metrics = nullptr;  // required
    // Set: every call needs a bearer token with the client role, and
    // PRIORITY_HIGH requests the priority role too; refusals are counted
    // and logged like any answer. Null: no authentication.
    std::shared_ptr<const AuthTokens> auth_tokens;
    // Stage 4: where ReportOutcome writes, and whose latent_sigma every
    // request gets. Null: ReportOutcome is FAILED_PRECONDITION.
    RolloutLog* rollout_log = nullptr;
  };

  PolicyService(const Options& options, const Parts& parts);

  // From now on new requests are answered UNAVAILABLE; in-flight ones finish.
  void BeginDrain() { draining_ = true; }
  // A call TransportAuthenticator refused before it reached the service
  // (and before its message was parsed): counted and logged as the
  // service's own refusals are. The transport knows no peer address, so
  // these lines share one error-log budget ("transport:unauthenticated").
  void RecordTransportRefusal(Rpc rpc, const absl::Status& refused) const;
  // One Act that came over a transport other than gRPC (the openpi
  // websocket front door, server/openpi/): what Submit() needs of it.
  struct ActCall {
    Rpc rpc = Rpc::kOpenpi;  // its label in gcvla_requests_total
    absl::Time deadline = absl::InfiniteFuture();
    // True once the caller went away (its connection closed); null: never.
    std::function<bool()> is_cancelled;
    std::string tenant = "default";  // Caller::tenant, whose share it runs in
    std::string log_key;             // whose error-log budget (PeerLogKey)
  };
  using ActDone = std::function<void(const absl::Status&)>;
  // The one Act path (Route -> Queue::Reserve -> decode -> Schedule) for a
  // request a transport authenticated itself (`call.tenant`): refused
  // UNAVAILABLE while draining, counted and logged as an Act answer is.
  // `done` runs exactly once, on this thread if the request never reaches
  // the queue, else on a model worker; `response` is filled when it is OK
  // and must live until then. PRIORITY_HIGH is the transport's to check.
  void SubmitAct(ActCall call, const v1::ActRequest& request,
                 v1::ActResponse* response, ActDone done);
  // An answer a transport gave without SubmitAct (an observation that did
  // not map to an ActRequest): counted and logged as every answer is.
  void RecordTransportAnswer(Rpc rpc, const std::string& episode_id,
                             absl::Time start, const std::string& log_key,
                             const absl::Status& status) const;
  // When the last Act call or stream message arrived (InfinitePast: none).
  absl::Time last_arrival() const {
    return absl::FromUnixMicros(last_arrival_us_.load());
  }

  grpc::ServerUnaryReactor* Act(grpc::CallbackServerContext* context,
                                const v1::ActRequest* request,
                                v1::ActResponse* response) override;
  grpc::ServerBidiReactor<v1::ActRequest, v1::ActResponse>* StreamActions(
      grpc::CallbackServerContext* context) override;
  grpc::ServerUnaryReactor* GetModelInfo(grpc::CallbackServerContext* context,
                                         const v1::GetModelInfoRequest* request,
                                         v1::ModelInfo* info) override;
  grpc::ServerUnaryReactor* ReportOutcome(
      grpc::CallbackServerContext* context,
      const v1::ReportOutcomeRequest* request,
      v1::ReportOutcomeResponse* response) override;
  grpc::ServerUnaryReactor* ListModels(
      grpc::CallbackServerContext* context,
      const v1::ListModelsRequest* request,
      v1::ListModelsResponse* response) override;
  // Hands the reload to the maintenance thread and returns; the call is
  // answered when that reload ends, or at its deadline or cancellation
  // (the reload goes on), whichever comes first.
  grpc::ServerUnaryReactor* ReloadModels(
      grpc::CallbackServerContext* context,
      const v1::ReloadModelsRequest* request,
      v1::ListModelsResponse* response) override;

 private:
  // One StreamActions call: one episode, its messages answered in order.
  class StreamReactor;
  // One ReloadModels call, answered from the maintenance thread.
  class ReloadReactor;

  // Called with the response filled (on OK) and the call's final status.
  using Completion = std::function<void(const grpc::Status&)>;

  // Which request an answer belongs to, for metrics and logs.
  struct RequestTag {
    Rpc rpc = Rpc::kAct;
    std::string episode_id;
    int64_t step = -1;  // -1: not known (the request did not decode)
    absl::Time start;
    // Whose error-log budget an error line spends (LogKey).
    std::string log_key;
  };

  // Decodes `request` and schedules it; `done` runs exactly once, on this
  // thread if the request never reaches the queue, else on a model worker.
  // `rpc` is Act or StreamActions (one call per stream message).
  // `tenant` is the caller's (Caller::tenant), whose share it is run in;
  // `log_key` its LogKey. Admission is one decision, before decoding: room
  // in the version's queue for the request's level and tenant
  // (ActScheduler::Queue::Reserve, which also bounds the decodes running at
  // once).
  void Submit(Rpc rpc, const v1::ActRequest& request, v1::ActResponse* response,
              absl::Time deadline, std::function<bool()> is_cancelled,
              const std::string& tenant, std::string log_key, Completion done);
  void Respond(const ServedVersion& version, const ActTask& task,
               absl::StatusOr<ActResult> result, const BatchTiming& timing,
               const RequestTag& tag, absl::Duration preprocess,
               v1::ActResponse* response, const Completion& done) const;
  // RecordAnswer(), one fewer in flight, then `done`.
  void Finish(const RequestTag& tag, const grpc::Status& status,
              const Completion& done) const;
  // Counts and, if it is an error or the access log is on, logs one answer.
  void RecordAnswer(const RequestTag& tag, const grpc::Status& status) const;
  // The caller: the default Caller (every role, tenant "default") without
  // auth_tokens, else the roles and tenant of the call's bearer token.
  // UNAUTHENTICATED without a known token, PERMISSION_DENIED without
  // `needed` (the client role, for every call but ReloadModels, which needs
  // admin).
  absl::StatusOr<Caller> Authenticate(
      const grpc::CallbackServerContext& context,
      Role needed = Role::kClient) const;
  // Queues the outcome, as `tenant`'s, for the rollout log:
  // FAILED_PRECONDITION without one, INVALID_ARGUMENT for a bad episode
  // id, RESOURCE_EXHAUSTED past the tenant's rate or when the log's queue
  // is full, PERMISSION_DENIED when only other tenants ran the episode
  // here (EpisodeOwners).
  absl::Status RecordOutcome(const v1::ReportOutcomeRequest& request,
                             const std::string& tenant);
  // Who an error line of this call is charged to: "tenant:<name>" when the
  // call carries a token the server knows (`caller` is its Authenticate()
  // answer: OK, or PERMISSION_DENIED for a known token without the role),
  // else "ip:<address>" (the port dropped: one client, many connections).
  std::string LogKey(const grpc::CallbackServerContext& context,
                     const absl::StatusOr<Caller>& caller) const;
  // Options::stream_idle_timeout_ms; InfiniteDuration for 0.
  absl::Duration stream_idle_timeout() const;
  // PERMISSION_DENIED when `request` asks for PRIORITY_HIGH and `roles`
  // lack the priority role.
  static grpc::Status CheckPriority(const v1::ActRequest& request,
                                    RoleSet roles);

  const Options options_;
  const Parts parts_;
  ModelManager* const models_;
  ServerMetrics* const metrics_;
  OutcomeAdmission outcome_admission_;
  EpisodeOwners episode_owners_;
  mutable PeerLogRateLimiter error_log_limiter_;
  std::atomic<bool> draining_{false};
  std::atomic<int64_t> last_arrival_us_{
      absl::ToUnixMicros(absl::InfinitePast())};
};

grpc::Status ToGrpcStatus(const absl::Status& status);

}  // namespace gcvla

#endif  // GCVLA_SERVER_POLICY_SERVICE_H_
