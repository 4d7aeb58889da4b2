#ifndef GCVLA_CLIENT_GC_OVERLAY_H_
#define GCVLA_CLIENT_GC_OVERLAY_H_

// Draws a view's 10x10 GC change-magnitude map over its camera image, for a
// person looking at where the model expects the geometry to change.
// Stateless; safe from any thread.

#include <opencv2/core/mat.hpp>
#include <vector>

#include "absl/status/statusor.h"

namespace gcvla::client {

// Returns a new RGB image the size of `rgb` (8-bit, 3 channels). Each map
// cell covers its block of the image (nearest-neighbour upsampling: a GC
// slot is one patch-grid cell, so the blocks are the model's resolution and
// no interpolation invents structure or overshoots between cells). The map
// is normalized by its max (negatives and NaN count as 0) and colorized with
// COLORMAP_JET; each pixel blends in its colour with weight alpha * m, so
// cells with no predicted change keep the image as is and an all-zero map
// returns the input unchanged. `map10x10` is row-major (row = image y).
absl::StatusOr<cv::Mat> OverlayMagnitudeMap(const cv::Mat& rgb,
                                            const std::vector<float>& map10x10,
                                            float alpha = 0.45f);

// The input as a letterboxing server sees it: centred on a black square the
// size of its long side. Magnitude maps of a "letterbox" package cover this
// square, not the original frame. Returns `rgb` itself when already square.
cv::Mat LetterboxToSquare(const cv::Mat& rgb);

}  // namespace gcvla::client

#endif  // GCVLA_CLIENT_GC_OVERLAY_H_
