#ifndef GCVLA_SIM_MUJOCO_EGL_CONTEXT_H_
#define GCVLA_SIM_MUJOCO_EGL_CONTEXT_H_

#include <memory>

#include "absl/status/statusor.h"

namespace gcvla::sim {

// A headless desktop-OpenGL context through EGL, for MuJoCo's offscreen
// renderer: on an EGL device when one is enumerated (Mesa's software device
// on machines without /dev/dri, so llvmpipe), else on Mesa's surfaceless
// platform, else the default display; a small pbuffer surface (MuJoCo draws
// into its own framebuffer object). Owns the context and the surface; the
// display is shared by the process and never terminated. A context is
// current on at most one thread: MakeCurrent() binds it to the calling
// thread and Release() unbinds it, so one thread at a time may use it.
class EglContext {
 public:
  static absl::StatusOr<std::unique_ptr<EglContext>> Create();
  ~EglContext();

  EglContext(const EglContext&) = delete;
  EglContext& operator=(const EglContext&) = delete;

  absl::Status MakeCurrent();
  void Release();

 private:
  EglContext(void* display, void* surface, void* context)
      : display_(display), surface_(surface), context_(context) {}

  void* const display_;  // EGLDisplay
  void* const surface_;  // EGLSurface
  void* const context_;  // EGLContext
};

}  // namespace gcvla::sim

#endif  // GCVLA_SIM_MUJOCO_EGL_CONTEXT_H_
