// Subcommands of `volroam` register themselves here (one file per command), so main() stays a
// switchboard and new commands need no edit of it.
#pragma once

#include <functional>
#include <string>
#include <vector>

#include <CLI/CLI.hpp>

namespace volroam::app {

// `setup` adds the subcommand to `root` and installs a callback that returns the exit code
// through `exit_code`.
using CommandSetup = std::function<void(CLI::App& root, int& exit_code)>;

struct CommandRegistrar {
  CommandRegistrar(const char* name, CommandSetup setup);
};

std::vector<std::pair<std::string, CommandSetup>>& commandRegistry();

// `volroam bench KIND`: each benchmark registers a sub-subcommand of `bench` the same way.
struct BenchRegistrar {
  BenchRegistrar(const char* name, CommandSetup setup);
};
std::vector<std::pair<std::string, CommandSetup>>& benchRegistry();

// Prints "volroam: <message>" on one line to stderr; returns the exit code for failures (1).
int fail(const std::string& message);

// True when stderr is a terminal (progress bars only then).
bool stderrIsTerminal();

}  // namespace volroam::app
