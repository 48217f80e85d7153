#include "app/bench_util.h"

#include <sys/wait.h>

#include <algorithm>
#include <cerrno>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <thread>
#include <unistd.h>

namespace volroam::app {

std::string machineDescription() {
  std::ifstream in("/proc/cpuinfo");
  std::string line, model = "unknown CPU";
  while (std::getline(in, line))
    if (line.rfind("model name", 0) == 0) {
      model = line.substr(line.find(':') + 2);
      break;
    }
  return model + ", " + std::to_string(std::thread::hardware_concurrency()) + " cores";
}

std::string commandLine() {
  std::ifstream in("/proc/self/cmdline", std::ios::binary);
  std::string all((std::istreambuf_iterator<char>(in)), {}), out;
  for (char c : all) out += c == '\0' ? ' ' : c;
  if (!out.empty() && out.back() == ' ') out.pop_back();
  return out;
}

Status writeJsonAtomically(const std::string& path, const nlohmann::json& j) {
  const std::string temp = path + ".tmp-" + std::to_string(::getpid());
  {
    std::ofstream out(temp);
    out << j.dump(2) << "\n";
    if (!out) {
      std::filesystem::remove(temp);
      return makeError(path + ": cannot write JSON");
    }
  }
  std::error_code ec;
  std::filesystem::rename(temp, path, ec);
  if (ec) {
    std::filesystem::remove(temp);
    return makeError(path + ": cannot rename into place: " + ec.message());
  }
  return Ok{};
}

bool runGnuplot(const std::string& script) {
  const std::string path = std::filesystem::temp_directory_path() /
                           ("volroam-plot-" + std::to_string(::getpid()) + ".gp");
  {
    std::ofstream out(path);
    out << script;
  }
  const int rc = std::system(("gnuplot " + path + " 2>/dev/null").c_str());
  std::filesystem::remove(path);
  if (rc != 0) {
    std::fprintf(stderr, "volroam: gnuplot failed or is not installed; chart skipped\n");
    return false;
  }
  return true;
}

double percentile(std::vector<double> v, double q) {
  if (v.empty()) return 0.0;
  std::sort(v.begin(), v.end());
  return v[std::min(v.size() - 1, static_cast<std::size_t>(q * double(v.size() - 1) + 0.5))];
}

double mean(const std::vector<double>& v) {
  double s = 0.0;
  for (double x : v) s += x;
  return v.empty() ? 0.0 : s / double(v.size());
}

namespace {

// The child's side of runInChild: never returns into the parent's frames.
[[noreturn]] void childMain(int fd, const std::function<nlohmann::json()>& work) {
  nlohmann::json j;
  try {
    j = work();
  } catch (const std::exception& e) {
    j = {{"error", e.what()}};
  } catch (...) {
    j = {{"error", "unknown exception"}};
  }
  const std::string text = j.dump(-1, ' ', false, nlohmann::json::error_handler_t::replace);
  for (std::size_t done = 0; done < text.size();) {
    const ssize_t n = ::write(fd, text.data() + done, text.size() - done);
    if (n < 0 && errno == EINTR) continue;
    if (n <= 0) _exit(2);
    done += std::size_t(n);
  }
  _exit(0);
}

}  // namespace

Expected<ChildResult> runInChild(const std::function<nlohmann::json()>& work) {
  int fds[2];
  if (::pipe(fds) != 0) return makeError(std::string("benchmark child: pipe failed: ") + std::strerror(errno));
  std::fflush(stdout);  // else the child's copy of the buffer could be written twice
  const pid_t pid = ::fork();
  if (pid < 0) {
    const int e = errno;
    ::close(fds[0]);
    ::close(fds[1]);
    return makeError(std::string("benchmark child: fork failed: ") + std::strerror(e));
  }
  if (pid == 0) {
    ::close(fds[0]);
    childMain(fds[1], work);
  }
  ::close(fds[1]);
  std::string text;
  char buf[4096];
  for (ssize_t n; (n = ::read(fds[0], buf, sizeof buf)) != 0;) {
    if (n > 0) text.append(buf, std::size_t(n));
    else if (errno != EINTR) break;
  }
  ::close(fds[0]);
  int status = 0;
  ChildResult r;
  pid_t waited;
  while ((waited = ::wait4(pid, &status, 0, &r.usage)) < 0 && errno == EINTR) {
  }
  if (waited < 0) return makeError(std::string("benchmark child: wait4 failed: ") + std::strerror(errno));
  if (WIFSIGNALED(status))
    return makeError("benchmark child was killed by signal " + std::to_string(WTERMSIG(status)) + " (" +
                     strsignal(WTERMSIG(status)) + ")");
  if (!WIFEXITED(status) || WEXITSTATUS(status) != 0)
    return makeError("benchmark child exited with status " + std::to_string(WEXITSTATUS(status)));
  r.json = nlohmann::json::parse(text, nullptr, false);
  if (r.json.is_discarded())
    return makeError("benchmark child: its output (" + std::to_string(text.size()) + " bytes) is not JSON");
  if (r.json.is_object() && r.json.contains("error"))
    return makeError(r.json["error"].is_string() ? r.json["error"].get<std::string>() : r.json["error"].dump());
  return r;
}

}  // namespace volroam::app
