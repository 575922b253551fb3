// rsca.hpp: a thin header-only C++17 wrapper of rsca.h (RAII and exceptions, nothing else).
//
//   rsca::Client c("demo", spec_json);            // throws rsca::Error on failure
//   float obs[4] = {...}, act[1];
//   c.reset(obs, 4, act, 1);
//   while (c.step(obs, 4, reward, 0, act, 1)) { ... }   // false: RSCA_DONE (episode over)
//   rsca_info info = c.last();
//
// The client closes its session in its destructor (errors there are ignored; call close() to
// see them). It is movable, not copyable; one thread at a time, as rsca.h says.
#ifndef RSCA_HPP
#define RSCA_HPP

#include <stdexcept>
#include <string>
#include <utility>

#include "rsca.h"

namespace rsca {

// An rsca call's failure: its status, the daemon's protocol code (0 when none), the message.
class Error : public std::runtime_error {
  public:
    Error(rsca_status status, uint32_t code, const std::string &message)
        : std::runtime_error(std::string(rsca_status_name(status)) + ": " + message),
          status_(status), code_(code) {}
    rsca_status status() const noexcept { return status_; }
    uint32_t code() const noexcept { return code_; }

  private:
    rsca_status status_;
    uint32_t code_;
};

namespace detail {
inline Error error(const rsca_client *c, rsca_status s) {
    std::string msg(rsca_last_error(c, nullptr, 0) + 1, '\0');
    size_t n = rsca_last_error(c, &msg[0], msg.size());
    msg.resize(n < msg.size() ? n : msg.size() - 1);
    return Error(s, rsca_last_error_code(c), msg);
}
}  // namespace detail

// One session with the daemon (rsca_client).
class Client {
  public:
    Client(const char *instance, const std::string &spec, const rsca_options *opts = nullptr) {
        rsca_status s = rsca_client_connect(instance, spec.c_str(), opts, &c_);
        if (s != RSCA_OK) throw detail::error(nullptr, s);
    }
    Client(const Client &) = delete;
    Client &operator=(const Client &) = delete;
    Client(Client &&o) noexcept : c_(std::exchange(o.c_, nullptr)) {}
    Client &operator=(Client &&o) noexcept {
        if (this != &o) {
            rsca_close(c_);
            c_ = std::exchange(o.c_, nullptr);
        }
        return *this;
    }
    ~Client() { rsca_close(c_); }

    // rsca_reset / rsca_reset_ex: the first action.
    void reset(const float *obs, size_t n, float *action_out, size_t m,
               const float *client_action = nullptr, size_t k = 0) {
        check(rsca_reset_ex(c_, obs, n, client_action, k, action_out, m));
    }
    // rsca_step_ex: true with the next action in action_out, false when the episode ended.
    bool step(const float *obs, size_t n, float reward, uint32_t flags, float *action_out,
              size_t m, const float *client_action = nullptr, size_t k = 0,
              float difficulty = 0.0f) {
        return check(rsca_step_ex(c_, obs, n, reward, flags, client_action, k, difficulty,
                                  action_out, m)) == RSCA_OK;
    }
    // rsca_last: the last reply's mode, α, signals, phase, timings.
    rsca_info last() {
        rsca_info info;
        check(rsca_last(c_, &info));
        return info;
    }
    // rsca_close, reporting its error; the object is empty afterwards.
    void close() {
        rsca_status s = rsca_close(std::exchange(c_, nullptr));
        if (s != RSCA_OK) throw detail::error(nullptr, s);
    }
    rsca_client *get() const noexcept { return c_; }

  private:
    rsca_status check(rsca_status s) {
        if (s != RSCA_OK && s != RSCA_DONE) throw detail::error(c_, s);
        return s;
    }
    rsca_client *c_ = nullptr;
};

}  // namespace rsca

#endif
