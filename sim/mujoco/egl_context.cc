#include "sim/mujoco/egl_context.h"

#include <EGL/egl.h>
#include <EGL/eglext.h>

#include <vector>

#include "absl/status/status.h"
#include "absl/strings/str_format.h"

namespace gcvla::sim {
namespace {

// -> an initialized display, or EGL_NO_DISPLAY; tries the device platform
// (EGL_EXT_platform_device), then Mesa's surfaceless one, then the default.
EGLDisplay InitializeDisplay() {
  std::vector<EGLDisplay> candidates;
  auto query_devices = reinterpret_cast<PFNEGLQUERYDEVICESEXTPROC>(
      eglGetProcAddress("eglQueryDevicesEXT"));
  auto platform_display = reinterpret_cast<PFNEGLGETPLATFORMDISPLAYEXTPROC>(
      eglGetProcAddress("eglGetPlatformDisplayEXT"));
  if (query_devices != nullptr && platform_display != nullptr) {
    EGLDeviceEXT devices[8];
    EGLint count = 0;
    if (query_devices(8, devices, &count) && count > 0) {
      for (EGLint i = 0; i < count; ++i) {
        candidates.push_back(
            platform_display(EGL_PLATFORM_DEVICE_EXT, devices[i], nullptr));
      }
    }
  }
  if (platform_display != nullptr) {
    candidates.push_back(platform_display(EGL_PLATFORM_SURFACELESS_MESA,
                                          EGL_DEFAULT_DISPLAY, nullptr));
  }
  candidates.push_back(eglGetDisplay(EGL_DEFAULT_DISPLAY));
  for (EGLDisplay display : candidates) {
    EGLint major = 0, minor = 0;
    if (display != EGL_NO_DISPLAY && eglInitialize(display, &major, &minor)) {
      return display;
    }
  }
  return EGL_NO_DISPLAY;
}

EGLDisplay SharedDisplay() {
  static const EGLDisplay display = InitializeDisplay();  // thread-safe init
  return display;
}

}  // namespace

absl::StatusOr<std::unique_ptr<EglContext>> EglContext::Create() {
  EGLDisplay display = SharedDisplay();
  if (display == EGL_NO_DISPLAY) {
    return absl::UnavailableError(
        "EGL: no display could be initialized (needs libegl1 and Mesa's "
        "libegl-mesa0 + libgl1-mesa-dri; deploy/install-deps.sh)");
  }
  const EGLint config_attributes[] = {EGL_SURFACE_TYPE,
                                      EGL_PBUFFER_BIT,
                                      EGL_RENDERABLE_TYPE,
                                      EGL_OPENGL_BIT,
                                      EGL_RED_SIZE,
                                      8,
                                      EGL_GREEN_SIZE,
                                      8,
                                      EGL_BLUE_SIZE,
                                      8,
                                      EGL_ALPHA_SIZE,
                                      8,
                                      EGL_DEPTH_SIZE,
                                      24,
                                      EGL_STENCIL_SIZE,
                                      8,
                                      EGL_NONE};
  EGLConfig config;
  EGLint configs = 0;
  if (!eglChooseConfig(display, config_attributes, &config, 1, &configs) ||
      configs < 1) {
    return absl::UnavailableError(absl::StrFormat(
        "EGL: no RGBA8/depth24 pbuffer config for desktop OpenGL (error "
        "0x%x)",
        eglGetError()));
  }
  if (!eglBindAPI(EGL_OPENGL_API)) {
    return absl::UnavailableError(absl::StrFormat(
        "EGL: eglBindAPI(EGL_OPENGL_API) failed (error 0x%x)", eglGetError()));
  }
  const EGLint surface_attributes[] = {EGL_WIDTH, 16, EGL_HEIGHT, 16, EGL_NONE};
  EGLSurface surface =
      eglCreatePbufferSurface(display, config, surface_attributes);
  if (surface == EGL_NO_SURFACE) {
    return absl::UnavailableError(absl::StrFormat(
        "EGL: eglCreatePbufferSurface failed (error 0x%x)", eglGetError()));
  }
  EGLContext context =
      eglCreateContext(display, config, EGL_NO_CONTEXT, nullptr);
  if (context == EGL_NO_CONTEXT) {
    eglDestroySurface(display, surface);
    return absl::UnavailableError(absl::StrFormat(
        "EGL: eglCreateContext failed (error 0x%x)", eglGetError()));
  }
  return std::unique_ptr<EglContext>(new EglContext(display, surface, context));
}

EglContext::~EglContext() {
  eglMakeCurrent(display_, EGL_NO_SURFACE, EGL_NO_SURFACE, EGL_NO_CONTEXT);
  eglDestroyContext(display_, context_);
  eglDestroySurface(display_, surface_);
}

absl::Status EglContext::MakeCurrent() {
  if (!eglMakeCurrent(display_, surface_, surface_, context_)) {
    return absl::InternalError(absl::StrFormat(
        "EGL: eglMakeCurrent failed (error 0x%x)", eglGetError()));
  }
  return absl::OkStatus();
}

void EglContext::Release() {
  eglMakeCurrent(display_, EGL_NO_SURFACE, EGL_NO_SURFACE, EGL_NO_CONTEXT);
}

}  // namespace gcvla::sim
