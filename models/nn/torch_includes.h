// The narrow set of libtorch headers models/ uses (precompiled by CMake).
// Never include <torch/torch.h>: it costs ~20 s per translation unit here.
#ifndef GCVLA_MODELS_NN_TORCH_INCLUDES_H_
#define GCVLA_MODELS_NN_TORCH_INCLUDES_H_

#include <ATen/ATen.h>
#include <torch/nn/module.h>
#include <torch/nn/modules/container/modulelist.h>
#include <torch/nn/modules/conv.h>
#include <torch/nn/modules/embedding.h>
#include <torch/nn/modules/linear.h>
#include <torch/nn/modules/normalization.h>
#include <torch/nn/pimpl.h>

#endif  // GCVLA_MODELS_NN_TORCH_INCLUDES_H_
