// Shared by the benchmarks: the machine and command line they print, writing their JSON
// atomically (temp file, then rename), and running a measurement in a child process.
#pragma once

#include <sys/resource.h>

#include <functional>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

#include "volume/expected.h"

namespace volroam::app {

// "Intel(R) Xeon(R) ... , 2 cores" from /proc/cpuinfo.
std::string machineDescription();
// The command line of this process, as typed.
std::string commandLine();
// Writes `j` to `path` via a temporary file; an error names the file.
Status writeJsonAtomically(const std::string& path, const nlohmann::json& j);
// Runs gnuplot on `script`; false (and one line on stderr) when gnuplot is missing or fails.
bool runGnuplot(const std::string& script);
// The q-quantile (0..1) of `v` by nearest rank, and the mean; both 0 for an empty vector.
double percentile(std::vector<double> v, double q);
double mean(const std::vector<double>& v);

// What runInChild's child returned, and what it used (usage.ru_maxrss: its own peak RSS, KiB).
struct ChildResult {
  nlohmann::json json;
  struct rusage usage {};
};
// Runs `work` in a forked child, so that its resources (its peak RSS) are its own: the child writes
// the JSON `work` returns through a pipe and exits; the parent reads it and wait4s for the rusage.
// An error when the pipe or the fork fails, the child does not exit with 0, its output is not JSON,
// or the JSON has an "error" member (how `work` reports a failure; what it throws is reported so).
Expected<ChildResult> runInChild(const std::function<nlohmann::json()>& work);

}  // namespace volroam::app
