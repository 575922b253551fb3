// rsca.hpp against librsca.a (the static library): a session, a refused spec, an exception.
// Run by test_rsca with the instance of a live daemon; exit status 0 when every check held.
#include <cstdio>
#include <cstring>

#include "rsca.hpp"

int main(int argc, char **argv) {
    if (argc < 2) return 2;
    const char *spec =
        R"({"obs_dim": 4, "action": {"kind": "discrete", "n": 2}, "task": "cartpole",
            "l_layer": {"linear": {"weights": [0, -0.1, -1, -0.5, 0, 0.1, 1, 0.5],
            "bias": [0, 0]}}, "warmup_steps": 1000000})";
    int bad = 0;
    try {
        rsca::Client c(argv[1], spec);
        float obs[4] = {0, 0, 0.02f, 0}, act[1];
        c.reset(obs, 4, act, 1);
        bad += !c.step(obs, 4, 1.0f, 0, act, 1);
        bad += act[0] != 1.0f;
        bad += c.step(obs, 4, 1.0f, RSCA_TERMINATED, nullptr, 0);  // false: DONE
        bad += !c.last().done;
        rsca::Client moved = std::move(c);
        moved.close();
    } catch (const rsca::Error &e) {
        std::fprintf(stderr, "smoke: %s\n", e.what());
        return 1;
    }
    try {
        rsca::Client c(argv[1], "{\"obs_dim\": 0}");
        bad++;
    } catch (const rsca::Error &e) {
        bad += e.status() != RSCA_ERR_SPEC_INVALID;
        bad += std::strstr(e.what(), "RSCA_ERR_SPEC_INVALID") == nullptr;
    }
    std::printf("rsca.hpp smoke (static librsca): %s\n", bad ? "FAILED" : "ok");
    return bad ? 1 : 0;
}
