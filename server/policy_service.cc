#include "server/policy_service.h"

#include <cstdio>
#include <memory>
#include <optional>
#include <utility>

#include "absl/strings/escaping.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "server/log_text.h"
#include "server/model_info.h"
#include "server/reactor_handoff.h"
#include "server/response_encoder.h"
#include "server/stream_idle_timer.h"

namespace gcvla {
namespace {

absl::Time DeadlineOf(const grpc::CallbackServerContext* context) {
  const auto deadline = context->deadline();
  if (deadline == std::chrono::system_clock::time_point::max()) {
    return absl::InfiniteFuture();
  }
  return absl::FromChrono(deadline);
}

int64_t Micros(absl::Duration d) { return absl::ToInt64Microseconds(d); }

std::optional<absl::string_view> AuthorizationOf(
    const grpc::CallbackServerContext& context) {
  const auto& metadata = context.client_metadata();
  auto it = metadata.find("authorization");
  if (it == metadata.end()) return std::nullopt;
  return absl::string_view(it->second.data(), it->second.size());
}

}  // namespace

// One episode per stream, answered in order: read, act, write, read...
class PolicyService::StreamReactor
    : public grpc::ServerBidiReactor<v1::ActRequest, v1::ActResponse> {
 public:
  StreamReactor(PolicyService* service, grpc::CallbackServerContext* context)
      : service_(service),
        deadline_(DeadlineOf(context)),
        idle_(service->stream_idle_timeout(), [this] { FinishIdle(); }) {
    absl::StatusOr<Caller> caller = service_->Authenticate(*context);
    log_key_ = service_->LogKey(*context, caller);
    if (!caller.ok()) {
      const grpc::Status refused = ToGrpcStatus(caller.status());
      service_->RecordAnswer(
          {Rpc::kStreamActions, "", -1, absl::Now(), log_key_}, refused);
      Finish(refused);
      return;
    }
    caller_ = *std::move(caller);
    ReadNext();
  }

  void OnReadDone(bool ok) override {
    const HandOffOnReturn reaction(this);  // before OnDone (reactor_handoff.h)
    if (!idle_.Disarm()) return;  // closed as idle; FinishIdle() finishes
    if (!ok) {  // the client closed its side: the episode is over
      Finish(grpc::Status::OK);
      return;
    }
    service_->metrics_->act_requests_parsed_total.Increment();
    // The message is this reaction's alone from here: the reactor keeps
    // nothing of it (up to --max_message_bytes) while the stream idles.
    v1::ActRequest request;
    request.Swap(&request_);
    if (episode_id_.empty()) episode_id_ = request.episode_id();
    if (request.episode_id() != episode_id_) {
      const grpc::Status status(
          grpc::StatusCode::INVALID_ARGUMENT,
          absl::StrCat("episode_id: a stream carries one episode (\"",
                       ForLog(episode_id_, kMaxLoggedIdBytes), "\"), got \"",
                       ForLog(request.episode_id(), kMaxLoggedIdBytes), "\""));
      service_->RecordAnswer({Rpc::kStreamActions, request.episode_id(), -1,
                              absl::Now(), log_key_},
                             status);
      Finish(status);
      return;
    }
    if (grpc::Status refused = CheckPriority(request, caller_.roles);
        !refused.ok()) {
      service_->RecordAnswer({Rpc::kStreamActions, request.episode_id(), -1,
                              absl::Now(), log_key_},
                             refused);
      Finish(refused);
      return;
    }
    service_->Submit(
        Rpc::kStreamActions, request, &response_, deadline_,
        [this] { return cancelled_.load(); }, caller_.tenant, log_key_,
        [this](const grpc::Status& status) {
          if (status.ok()) {
            StartWrite(&response_);
          } else {
            Finish(status);
          }
        });
  }

  void OnWriteDone(bool ok) override {
    const HandOffOnReturn reaction(this);
    if (!ok) {
      Finish(grpc::Status(grpc::StatusCode::CANCELLED, "stream write failed"));
      return;
    }
    ReadNext();
  }

  void OnCancel() override {
    const HandOffOnReturn reaction(this);
    cancelled_ = true;
  }
  void OnDone() override {
    TakeOver(this);
    delete this;
  }

 private:
  void ReadNext() {
    idle_.Arm();
    StartRead(&request_);
  }
  // On an alarm thread, while the read is still pending (it then fails).
  void FinishIdle() {
    const grpc::Status idle(
        grpc::StatusCode::DEADLINE_EXCEEDED,
        absl::StrCat("stream idle timeout: no message for ",
                     absl::FormatDuration(service_->stream_idle_timeout()),
                     " (--stream_idle_timeout_s); the stream is closed, open "
                     "a new one to go on with the episode"));
    service_->metrics_->stream_idle_closes_total.Increment();
    service_->RecordAnswer(
        {Rpc::kStreamActions, episode_id_, -1, absl::Now(), log_key_}, idle);
    Finish(idle);
  }

  PolicyService* const service_;
  const absl::Time deadline_;
  Caller caller_;  // checked once at stream start
  std::string log_key_;
  std::string episode_id_;
  v1::ActRequest request_;  // the read in progress
  v1::ActResponse response_;
  std::atomic<bool> cancelled_{false};
  StreamIdleTimer idle_;  // last: its alarms may call FinishIdle()
};

// One ReloadModels call. The reload runs on the model lifecycle's thread
// (ModelManager::RequestReload); this reactor only waits for its answer,
// holding no gRPC thread. Whichever comes first answers the call: the
// reload's end (on the maintenance thread) or the call's cancellation or
// deadline (OnCancel); the other then finds the call answered.
class PolicyService::ReloadReactor : public grpc::ServerUnaryReactor {
 public:
  ReloadReactor(PolicyService* service, grpc::CallbackServerContext* context,
                v1::ListModelsResponse* response)
      : service_(service), deadline_(DeadlineOf(context)) {
    const absl::StatusOr<Caller> caller =
        service_->Authenticate(*context, Role::kAdmin);
    absl::Status answer = caller.status();
    call_ = std::make_shared<Call>(this, response,
                                   service_->LogKey(*context, caller));
    if (answer.ok() && service_->draining_) {
      answer = absl::UnavailableError("server is draining");
    }
    if (!answer.ok()) {
      Answer(*call_, service_, answer);
      return;
    }
    service_->models_->RequestReload(
        [call = call_, service = service_](const absl::Status& reloaded) {
          Answer(*call, service, reloaded);
        });
  }

  void OnCancel() override {
    const HandOffOnReturn reaction(this);
    Answer(*call_, service_,
           absl::Now() >= deadline_
               ? absl::DeadlineExceededError(
                     "ReloadModels: the deadline passed before the reload "
                     "finished; it goes on on the maintenance thread "
                     "(ListModels shows its result)")
               : absl::CancelledError(
                     "ReloadModels: cancelled; the reload goes on on the "
                     "maintenance thread"));
  }
  void OnDone() override {
    TakeOver(this);
    delete this;
  }

 private:
  // What the reload's completion holds: it may outlive the reactor.
  struct Call {
    Call(ReloadReactor* r, v1::ListModelsResponse* out, std::string key)
        : reactor(r),
          response(out),
          start(absl::Now()),
          log_key(std::move(key)) {}
    absl::Mutex mu;
    ReloadReactor* reactor ABSL_GUARDED_BY(mu);  // null once answered
    v1::ListModelsResponse* const response;      // gRPC's, live until OnDone
    const absl::Time start;
    const std::string log_key;
  };

  // The first answer wins; Finish() outside the lock, after which the
  // reactor may be gone.
  static void Answer(Call& call, PolicyService* service,
                     const absl::Status& answer) {
    ReloadReactor* reactor;
    {
      absl::MutexLock lock(&call.mu);
      reactor = std::exchange(call.reactor, nullptr);
    }
    if (reactor == nullptr) return;
    if (answer.ok()) *call.response = service->models_->List();
    const grpc::Status status = ToGrpcStatus(answer);
    service->RecordAnswer(
        {Rpc::kReloadModels, "", -1, call.start, call.log_key}, status);
    reactor->Finish(status);
  }

  PolicyService* const service_;
  const absl::Time deadline_;
  std::shared_ptr<Call> call_;  // set in the constructor, then read only
};

grpc::Status ToGrpcStatus(const absl::Status& status) {
  return grpc::Status(static_cast<grpc::StatusCode>(status.code()),
                      std::string(status.message()));
}

absl::Status PolicyService::Options::Validate() const {
  if (max_remembered_episodes < 1) {
    return absl::InvalidArgumentError(
        absl::StrCat("max_remembered_episodes must be at least 1, got ",
                     max_remembered_episodes));
  }
  if (stream_idle_timeout_ms < 0) {
    return absl::InvalidArgumentError(absl::StrCat(
        "stream_idle_timeout_ms must be >= 0, got ", stream_idle_timeout_ms));
  }
  return outcomes.Validate();
}

void PolicyService::RecordTransportRefusal(Rpc rpc,
                                           const absl::Status& refused) const {
  RecordAnswer({rpc, "", -1, absl::Now(), "transport:unauthenticated"},
               ToGrpcStatus(refused));
}

void PolicyService::SubmitAct(ActCall call, const v1::ActRequest& request,
                              v1::ActResponse* response, ActDone done) {
  std::function<bool()> is_cancelled = std::move(call.is_cancelled);
  if (!is_cancelled) is_cancelled = [] { return false; };
  Submit(call.rpc, request, response, call.deadline, std::move(is_cancelled),
         call.tenant, std::move(call.log_key),
         [done = std::move(done)](const grpc::Status& status) {
           done(status.ok() ? absl::OkStatus()
                            : absl::Status(static_cast<absl::StatusCode>(
                                               status.error_code()),
                                           status.error_message()));
         });
}

void PolicyService::RecordTransportAnswer(Rpc rpc,
                                          const std::string& episode_id,
                                          absl::Time start,
                                          const std::string& log_key,
                                          const absl::Status& status) const {
  RecordAnswer({rpc, episode_id, -1, start, log_key}, ToGrpcStatus(status));
}

absl::Duration PolicyService::stream_idle_timeout() const {
  return options_.stream_idle_timeout_ms == 0
             ? absl::InfiniteDuration()
             : absl::Milliseconds(options_.stream_idle_timeout_ms);
}

PolicyService::PolicyService(const Options& options, const Parts& parts)
    : options_(options),
      parts_(parts),
      models_(parts.models),
      metrics_(parts.metrics),
      outcome_admission_(options.outcomes),
      episode_owners_(static_cast<size_t>(options.max_remembered_episodes)),
      error_log_limiter_({{options.error_log_lines_per_second,
                           options.error_log_bytes_per_second},
                          options.error_log_lines_per_second_per_peer,
                          options.error_log_bytes_per_second_per_peer}) {}

grpc::ServerUnaryReactor* PolicyService::Act(
    grpc::CallbackServerContext* context, const v1::ActRequest* request,
    v1::ActResponse* response) {
  grpc::ServerUnaryReactor* reactor = context->DefaultReactor();
  metrics_->act_requests_parsed_total.Increment();
  absl::StatusOr<Caller> caller = Authenticate(*context);
  const grpc::Status refused = caller.ok()
                                   ? CheckPriority(*request, caller->roles)
                                   : ToGrpcStatus(caller.status());
  if (!refused.ok()) {
    RecordAnswer({Rpc::kAct, request->episode_id(), -1, absl::Now(),
                  LogKey(*context, caller)},
                 refused);
    reactor->Finish(refused);
    return reactor;
  }
  Submit(
      Rpc::kAct, *request, response, DeadlineOf(context),
      [context] { return context->IsCancelled(); }, caller->tenant,
      LogKey(*context, caller),
      [reactor](const grpc::Status& status) { reactor->Finish(status); });
  return reactor;
}

grpc::ServerBidiReactor<v1::ActRequest, v1::ActResponse>*
PolicyService::StreamActions(grpc::CallbackServerContext* context) {
  return new StreamReactor(this, context);
}

grpc::ServerUnaryReactor* PolicyService::GetModelInfo(
    grpc::CallbackServerContext* context,
    const v1::GetModelInfoRequest* request, v1::ModelInfo* info) {
  const absl::Time start = absl::Now();
  const absl::StatusOr<Caller> caller = Authenticate(*context);
  absl::Status answer = caller.status();
  if (answer.ok()) {
    absl::StatusOr<v1::ModelInfo> found = models_->Info(request->model());
    if (found.ok()) {
      *info = *std::move(found);
    } else {
      answer = found.status();
    }
  }
  const grpc::Status status = ToGrpcStatus(answer);
  grpc::ServerUnaryReactor* reactor = context->DefaultReactor();
  RecordAnswer({Rpc::kGetModelInfo, "", -1, start, LogKey(*context, caller)},
               status);
  reactor->Finish(status);
  return reactor;
}

grpc::ServerUnaryReactor* PolicyService::ReportOutcome(
    grpc::CallbackServerContext* context,
    const v1::ReportOutcomeRequest* request, v1::ReportOutcomeResponse*) {
  const absl::Time start = absl::Now();
  const absl::StatusOr<Caller> caller = Authenticate(*context);
  absl::Status status = caller.status();
  if (status.ok()) status = RecordOutcome(*request, caller->tenant);
  const grpc::Status answer = ToGrpcStatus(status);
  RecordAnswer({Rpc::kReportOutcome, request->episode_id(), -1, start,
                LogKey(*context, caller)},
               answer);
  grpc::ServerUnaryReactor* reactor = context->DefaultReactor();
  reactor->Finish(answer);
  return reactor;
}

grpc::ServerUnaryReactor* PolicyService::ListModels(
    grpc::CallbackServerContext* context, const v1::ListModelsRequest*,
    v1::ListModelsResponse* response) {
  const absl::Time start = absl::Now();
  const absl::StatusOr<Caller> caller = Authenticate(*context);
  const grpc::Status status = ToGrpcStatus(caller.status());
  if (status.ok()) *response = models_->List();
  RecordAnswer({Rpc::kListModels, "", -1, start, LogKey(*context, caller)},
               status);
  grpc::ServerUnaryReactor* reactor = context->DefaultReactor();
  reactor->Finish(status);
  return reactor;
}

grpc::ServerUnaryReactor* PolicyService::ReloadModels(
    grpc::CallbackServerContext* context, const v1::ReloadModelsRequest*,
    v1::ListModelsResponse* response) {
  return new ReloadReactor(this, context, response);
}

absl::Status PolicyService::RecordOutcome(
    const v1::ReportOutcomeRequest& request, const std::string& tenant) {
  if (parts_.rollout_log == nullptr) {
    return absl::FailedPreconditionError(
        "ReportOutcome: this server writes no rollout log (start it with "
        "--rollout_log_dir)");
  }
  const int max_id_bytes = models_->limits().max_episode_id_bytes;
  if (request.episode_id().empty() ||
      request.episode_id().size() > size_t(max_id_bytes)) {
    return absl::InvalidArgumentError(
        absl::StrCat("episode_id: must be 1..", max_id_bytes, " bytes, got ",
                     request.episode_id().size()));
  }
  if (absl::Status admitted = outcome_admission_.Admit(tenant, absl::Now());
      !admitted.ok()) {
    return admitted;
  }
  // Which tenant is not said: the caller learns only that it is not its.
  if (episode_owners_.Check(tenant, request.episode_id()) ==
      EpisodeOwners::Verdict::kRanByOthers) {
    return absl::PermissionDeniedError(
        "ReportOutcome: another tenant ran this episode here; a tenant "
        "labels only the episodes it ran");
  }
  return parts_.rollout_log->AppendOutcome(tenant, request.episode_id(),
                                           request.success());
}

absl::StatusOr<Caller> PolicyService::Authenticate(
    const grpc::CallbackServerContext& context, Role needed) const {
  if (parts_.auth_tokens == nullptr) return Caller{};
  absl::StatusOr<Caller> caller =
      parts_.auth_tokens->Authenticate(AuthorizationOf(context));
  if (!caller.ok()) return caller.status();
  if (needed == Role::kAdmin && !HasRole(caller->roles, Role::kAdmin)) {
    return absl::PermissionDeniedError(
        "authorization: the token lacks the admin role, which ReloadModels "
        "needs");
  }
  if (needed == Role::kClient && !HasRole(caller->roles, Role::kClient)) {
    return absl::PermissionDeniedError(
        "authorization: the token lacks the client role, which every "
        "gcvla.v1.PolicyService call but ReloadModels needs");
  }
  return caller;
}

std::string PolicyService::LogKey(const grpc::CallbackServerContext& context,
                                  const absl::StatusOr<Caller>& caller) const {
  // Only a known token gets its tenant's budget: junk tokens, each new,
  // would otherwise buy a fresh budget per request. Without tokens every
  // call is tenant "default": the address tells the clients apart.
  if (parts_.auth_tokens != nullptr) {
    if (caller.ok()) return PeerLogKey(&*caller, context.peer());
    if (caller.status().code() == absl::StatusCode::kPermissionDenied) {
      // A known token without the role: rare, so identified again.
      absl::StatusOr<Caller> known =
          parts_.auth_tokens->Authenticate(AuthorizationOf(context));
      if (known.ok()) return PeerLogKey(&*known, context.peer());
    }
  }
  return PeerLogKey(nullptr, context.peer());
}

grpc::Status PolicyService::CheckPriority(const v1::ActRequest& request,
                                          RoleSet roles) {
  if (request.priority() != v1::PRIORITY_HIGH ||
      HasRole(roles, Role::kPriority)) {
    return grpc::Status::OK;
  }
  return grpc::Status(grpc::StatusCode::PERMISSION_DENIED,
                      "priority: PRIORITY_HIGH needs the priority role");
}

void PolicyService::Submit(Rpc rpc, const v1::ActRequest& request,
                           v1::ActResponse* response, absl::Time deadline,
                           std::function<bool()> is_cancelled,
                           const std::string& tenant, std::string log_key,
                           Completion done) {
  RequestTag tag{rpc, request.episode_id(), -1, absl::Now(),
                 std::move(log_key)};
  last_arrival_us_ = absl::ToUnixMicros(tag.start);
  metrics_->in_flight_requests.Increment();
  if (draining_) {
    Finish(tag,
           grpc::Status(grpc::StatusCode::UNAVAILABLE,
                        "server is draining; retry on another replica"),
           done);
    return;
  }
  // Room first: a request the queue cannot take is not decoded. The
  // reservation holds the request's room in its level (and counts it as
  // being decoded) until Schedule() makes it a queued task. Routing reads
  // the fingerprint the state names, unverified, and checks the episode
  // id's length first; every HMAC runs under a reservation.
  absl::StatusOr<ModelManager::Routing> routed = models_->Route(
      request.model(), request.state().blob(), request.episode_id());
  if (!routed.ok()) {
    Finish(tag, ToGrpcStatus(routed.status()), done);
    return;
  }
  std::shared_ptr<ServedVersion> version = std::move(routed->version);
  // The level is read here, before decoding; the decoder checks the enum.
  const Priority priority = request.priority() == v1::PRIORITY_HIGH
                                ? Priority::kHigh
                                : Priority::kNormal;
  absl::StatusOr<ActScheduler::Reservation> reservation =
      version->queue().Reserve(priority, tenant);
  if (!reservation.ok()) {
    Finish(tag, ToGrpcStatus(reservation.status()), done);
    return;
  }
  if (!routed->state_gone.ok()) {  // refused either way: as forged or as gone
    const absl::Status verified = version->decoder().codec().Verify(
        request.state().blob(), request.episode_id());
    Finish(tag, ToGrpcStatus(verified.ok() ? routed->state_gone : verified),
           done);
    return;
  }
  absl::StatusOr<DecodedRequest> decoded = version->decoder().Decode(request);
  if (!decoded.ok()) {
    Finish(tag, ToGrpcStatus(decoded.status()), done);
    return;
  }
  // Only now, its state verified, does the request count as the version's
  // use: a forged state naming a retired version does not keep it loaded.
  version->Touch(absl::Now());
  tag.step = decoded->step;
  decoded->tenant = tenant;
  if (parts_.rollout_log != nullptr) {
    decoded->input.options.latent_sigma = parts_.rollout_log->latent_sigma();
    episode_owners_.Record(tenant, request.episode_id());
  }
  const absl::Duration preprocess = absl::Now() - tag.start;
  metrics_->preprocess_seconds.Observe(absl::ToDoubleSeconds(preprocess));
  // gRPC cancels a call whose deadline passed; that is the deadline's doing,
  // so leave it to the scheduler's deadline check (DEADLINE_EXCEEDED).
  auto cancelled_by_client = [is_cancelled = std::move(is_cancelled),
                              deadline] {
    return is_cancelled() && absl::Now() < deadline;
  };
  auto task = std::make_unique<ActTask>(
      std::move(*decoded), deadline, priority, std::move(cancelled_by_client),
      // The version stays loaded until the request is answered.
      [this, version, tag, preprocess, response, done](
          const ActTask& task, absl::StatusOr<ActResult> result,
          const BatchTiming& timing) {
        Respond(*version, task, std::move(result), timing, tag, preprocess,
                response, done);
      });
  if (absl::Status status =
          version->queue().Schedule(*std::move(reservation), &task);
      !status.ok()) {
    Finish(tag, ToGrpcStatus(status), done);  // the task stayed with us
  }
}

void PolicyService::Respond(const ServedVersion& version, const ActTask& task,
                            absl::StatusOr<ActResult> result,
                            const BatchTiming& timing, const RequestTag& tag,
                            absl::Duration preprocess,
                            v1::ActResponse* response,
                            const Completion& done) const {
  if (!result.ok()) {
    Finish(tag, ToGrpcStatus(result.status()), done);
    return;
  }
  try {
    EncodeActResponse(*result, task.request(), version.model().config(),
                      version.fingerprint(), version.decoder().codec(),
                      response);
    response->mutable_model()->set_name(version.name());
    response->mutable_model()->set_version(version.version());
  } catch (const std::exception& e) {
    Finish(
        tag,
        grpc::Status(grpc::StatusCode::INTERNAL,
                     absl::StrCat("encoding the response failed: ", e.what())),
        done);
    return;
  }
  v1::ServerTiming* t = response->mutable_timing();
  t->set_queue_us(Micros(timing.batch_start - task.enqueue_time()));
  t->set_preprocess_us(Micros(preprocess));
  t->set_compute_us(Micros(timing.compute));
  t->set_batch_size(timing.batch_size);
  t->set_total_us(Micros(absl::Now() - tag.start));
  Finish(tag, grpc::Status::OK, done);
}

void PolicyService::Finish(const RequestTag& tag, const grpc::Status& status,
                           const Completion& done) const {
  RecordAnswer(tag, status);
  metrics_->in_flight_requests.Decrement();
  done(status);
}

void PolicyService::RecordAnswer(const RequestTag& tag,
                                 const grpc::Status& status) const {
  const absl::Duration latency = absl::Now() - tag.start;
  metrics_->RecordRequest(tag.rpc, status.error_code(),
                          absl::ToDoubleSeconds(latency));
  const bool error =
      !status.ok() && status.error_code() != grpc::StatusCode::CANCELLED;
  if (!error && !options_.access_log) return;
  // Ids and messages carry client bytes: cut and escaped, so one line stays
  // one bounded line.
  std::string line = absl::StrFormat(
      "gcvla_server: %s %s episode=\"%s\" step=%d code=%s latency_us=%d",
      error ? "error" : "access", RpcName(tag.rpc),
      ForLog(tag.episode_id, kMaxLoggedIdBytes), tag.step,
      GrpcCodeName(status.error_code()), Micros(latency));
  if (!status.ok()) {
    absl::StrAppend(&line, ": ",
                    ForLog(status.error_message(), kMaxLoggedMessageBytes));
  }
  if (error) {
    const PeerLogRateLimiter::Verdict verdict =
        error_log_limiter_.Allow(tag.log_key, absl::Now(), line.size() + 1);
    if (verdict == PeerLogRateLimiter::Verdict::kSuppress) return;
    if (verdict == PeerLogRateLimiter::Verdict::kLogLastForPeer) {
      absl::StrAppend(&line,
                      " (further errors of this client this second not "
                      "logged; gcvla_requests_total counts them)");
    }
    if (verdict == PeerLogRateLimiter::Verdict::kLogLastForAll) {
      absl::StrAppend(&line,
                      " (further errors this second not logged; "
                      "gcvla_requests_total counts them)");
    }
  }
  line.push_back('\n');
  std::fputs(line.c_str(), stderr);
}

}  // namespace gcvla
