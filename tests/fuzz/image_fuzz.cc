// CameraImage bytes + encoding -> DecodedPixels and PrepareImage (header
// checks, JPEG/PNG decode, resize). Input: byte 0 picks the encoding (RGB8,
// JPEG, PNG, or an unknown value) and the resize policy; bytes 1-4 are the
// little-endian width and height (u16 each); the rest is the image data.
// Accepted images come back exactly image_size^2 x 3 bytes; refusals are
// INVALID_ARGUMENT naming the field. The limits are small so that one input
// cannot decode for long.
#include <cstddef>
#include <cstdint>

#include "server/image_preprocessor.h"
#include "tests/fuzz/fuzz_util.h"

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  if (size < 5) return 0;
  static const gcvla::v1::ImageEncoding kEncodings[] = {
      gcvla::v1::IMAGE_ENCODING_RGB8, gcvla::v1::IMAGE_ENCODING_JPEG,
      gcvla::v1::IMAGE_ENCODING_PNG, gcvla::v1::IMAGE_ENCODING_UNSPECIFIED};
  gcvla::v1::CameraImage image;
  image.set_slot(gcvla::v1::CAMERA_SLOT_HEAD);
  image.set_encoding(kEncodings[data[0] % 4]);
  const gcvla::ResizePolicy policy = (data[0] >> 2) & 1
                                         ? gcvla::ResizePolicy::kLetterbox
                                         : gcvla::ResizePolicy::kStretch;
  image.set_width(data[1] | (data[2] << 8));
  image.set_height(data[3] | (data[4] << 8));
  image.set_data(data + 5, size - 5);

  gcvla::ImageLimits limits;
  limits.max_width = 1024;
  limits.max_height = 1024;
  limits.max_encoded_bytes = 1 << 20;
  const int image_size = gcvla::fuzz::TinyConfig().image_size;
  const char kField[] = "observation.images[0] (head)";

  const absl::StatusOr<int64_t> pixels =
      gcvla::DecodedPixels(image, image_size, limits, kField);
  if (!pixels.ok()) gcvla::fuzz::CheckRefusal(pixels.status(), kField);
  const absl::StatusOr<std::vector<uint8_t>> prepared =
      gcvla::PrepareImage(image, image_size, policy, limits, kField);
  if (!prepared.ok()) {
    gcvla::fuzz::CheckRefusal(prepared.status(), kField);
    return 0;
  }
  FUZZ_CHECK(pixels.ok(),
             "PrepareImage accepted what DecodedPixels refused: %s",
             pixels.status().ToString().c_str());
  FUZZ_CHECK(
      prepared->size() == static_cast<size_t>(image_size) * image_size * 3,
      "%zu bytes", prepared->size());
  return 0;
}
