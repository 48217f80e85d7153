// The text `volroam inspect` prints for a brick store, shared with `volroam demo`.
#pragma once

#include <cstdio>

#include "volume/brick_store.h"
#include "volume/transfer_function.h"

namespace volroam::app {

// Prints dims, spacing, value range, levels, node counts per level and, with a TF, transparent
// node counts per level. `tf_name` labels the TF column.
void printInspection(std::FILE* out, const BrickStore& store, const TransferFunction* tf,
                     const std::string& tf_name);

}  // namespace volroam::app
