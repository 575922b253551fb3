/*
 * inverted_pendulum: a MuJoCo control loop in plain C with rsca deciding every step.
 *
 * gymnasium's InvertedPendulum (inverted_pendulum.xml) stepped by libmujoco at 100 Hz (or
 * --rate 1000), a linear LQR L-layer carried in the session spec, and the daemon gating
 * between it and its CEM planner. Like `rsca demo`: the session first warms up as fast as it
 * can at nominal physics (warm-up transitions, the ensemble's fit, the calibration window);
 * then the paced run has three phases of equal length, nominal, shifted (--shift KNOB=MULT:
 * cart_mass=10 by default, which makes the L-layer drop the pole every few seconds; also
 * gravity=4, pole_mass=…) and back. Per phase
 * it prints the Slow-Mode share, mean α, the return (Σ reward, 1 per upright step), falls,
 * deadline misses and round-trip percentiles (of the hybrid wait by default: a wake-up from
 * blocking after the 10 ms sleep; `--wait spin` spins a core for the lowest latency).
 *
 *   cargo run -p rsca-cli -- serve --instance demo &     # or: rsca serve --instance demo
 *   make -C examples/c && ./examples/c/inverted_pendulum --instance demo --seconds 20
 */
#define _GNU_SOURCE
#include <errno.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include "pendulum.h"

struct phase {
    const char *name;
    long steps, slow, falls, misses;
    double alpha_sum, ret;
    double *rtt;
    long n_rtt;
};

static double now_s(void) {
    struct timespec t;
    clock_gettime(CLOCK_MONOTONIC, &t);
    return (double)t.tv_sec + (double)t.tv_nsec * 1e-9;
}

static int cmp_double(const void *a, const void *b) {
    double x = *(const double *)a, y = *(const double *)b;
    return (x > y) - (x < y);
}

static double quantile(double *v, long n, double q) {
    if (n == 0) return 0.0;
    return v[(long)((double)(n - 1) * q + 0.5)];
}

static void usage(void) {
    fprintf(stderr,
            "usage: inverted_pendulum [--instance NAME] [--seconds S] [--rate HZ]\n"
            "                         [--shift gravity|cart_mass|pole_mass=MULTIPLIER]\n"
            "                         [--warmup N] [--calibration-steps N] [--seed N]\n"
            "                         [--wait hybrid|spin|block] [--xml FILE]\n");
}

static void fail(rsca_client *c, const char *what, rsca_status s) {
    char msg[512];
    rsca_last_error(c, msg, sizeof msg);
    fprintf(stderr, "%s: %s: %s\n", what, rsca_status_name(s), msg);
}

int main(int argc, char **argv) {
    const char *instance = "default";
    const char *xml = RSCA_EXAMPLE_DIR "/inverted_pendulum.xml";
    double seconds = 20.0, rate = 100.0, shift = 10.0;
    const char *knob = "cart_mass";
    unsigned warmup = 3000, calibration = 3000;
    unsigned long seed = 0;
    rsca_options opts = {0}; /* hybrid wait (spin 20 us, then block), 5 s timeout */
    for (int i = 1; i < argc; i++) {
        const char *a = argv[i], *v = i + 1 < argc ? argv[i + 1] : NULL;
        if (!v) {
            usage();
            return 2;
        }
        if (!strcmp(a, "--instance")) instance = v;
        else if (!strcmp(a, "--seconds")) seconds = atof(v);
        else if (!strcmp(a, "--rate")) rate = atof(v);
        else if (!strcmp(a, "--shift")) {
            /* KNOB=MULTIPLIER, as `rsca demo --shift` */
            const char *eq = strchr(v, '=');
            if (!eq) {
                usage();
                return 2;
            }
            static char name[32];
            snprintf(name, sizeof name, "%.*s", (int)(eq - v), v);
            knob = name;
            shift = atof(eq + 1);
        }
        else if (!strcmp(a, "--warmup")) warmup = (unsigned)strtoul(v, NULL, 10);
        else if (!strcmp(a, "--calibration-steps")) calibration = (unsigned)strtoul(v, NULL, 10);
        else if (!strcmp(a, "--seed")) seed = strtoul(v, NULL, 10);
        else if (!strcmp(a, "--xml")) xml = v;
        else if (!strcmp(a, "--wait") && !strcmp(v, "spin")) opts.wait = RSCA_WAIT_SPIN;
        else if (!strcmp(a, "--wait") && !strcmp(v, "block")) opts.wait = RSCA_WAIT_BLOCK;
        else if (!strcmp(a, "--wait") && !strcmp(v, "hybrid")) opts.wait = RSCA_WAIT_HYBRID;
        else {
            usage();
            return 2;
        }
        i++;
    }
    int is_gravity = !strcmp(knob, "gravity"), is_cart = !strcmp(knob, "cart_mass"),
        is_pole = !strcmp(knob, "pole_mass");
    if (!(seconds > 0 && rate >= 1 && rate <= 10000 && shift > 0) ||
        !(is_gravity || is_cart || is_pole)) {
        usage();
        return 2;
    }
    pendulum_rng ^= (uint64_t)seed * 0x2545f4914f6cdd1dull;

    mjModel *m = pendulum_load(xml, rate);
    if (!m) return 1;
    mjData *d = mj_makeData(m);
    int pole = mj_name2id(m, mjOBJ_BODY, "pole");
    /* The knob: gravity, or a body's mass with its inertia (the same shape, k times heavier). */
    int body = is_cart ? mj_name2id(m, mjOBJ_BODY, "cart") : pole;
    double g0 = m->opt.gravity[2], mass0 = m->body_mass[body], inertia0[3];
    for (int i = 0; i < 3; i++) inertia0[i] = m->body_inertia[3 * body + i];

    /* A plan that would overrun half the period answers early (and counts a miss). */
    unsigned deadline_us = (unsigned)(0.5e6 / rate);
    char spec[1024];
    pendulum_spec(spec, sizeof spec, warmup, calibration, deadline_us, seed);
    rsca_client *c = NULL;
    rsca_status s = rsca_client_connect(instance, spec, &opts, &c);
    if (s != RSCA_OK) {
        fail(NULL, "connect", s);
        fprintf(stderr, "(is `rsca serve --instance %s` running?)\n", instance);
        return 1;
    }
    printf("rsca %s, MuJoCo %s: InvertedPendulum at %.0f Hz for %.0f s, %s x%g in the middle "
           "third\n",
           rsca_version(), mj_versionString(), rate, seconds, knob, shift);

    float obs[4], act[1];
    rsca_info info;
    pendulum_reset(m, d);
    pendulum_obs(d, obs);
    s = rsca_reset(c, obs, 4, act, 1);

    /* The warm-up, as fast as the loop can: until a reply is no longer warming up. */
    double t0 = now_s();
    long decisions = 0, transitions = 0;
    while (s == RSCA_OK || s == RSCA_DONE) {
        if (s == RSCA_DONE) {
            pendulum_reset(m, d);
            pendulum_obs(d, obs);
            s = rsca_reset(c, obs, 4, act, 1);
            continue;
        }
        decisions++;
        if (rsca_last(c, &info) != RSCA_OK || !info.warming_up) break;
        if (now_s() - t0 > 120.0) {
            fprintf(stderr, "still warming up after 120 s (%ld decisions)\n", decisions);
            return 1;
        }
        /* The fit runs on the daemon's idle-priority trainer thread: leave it a core. */
        if (info.uncertainty == 0.0 && transitions >= (long)warmup) nanosleep(
            &(struct timespec){0, 1000000}, NULL);
        d->ctrl[0] = act[0];
        pendulum_push(m, d, pole, rate);
        mj_step(m, d);
        transitions++;
        pendulum_obs(d, obs);
        s = rsca_step(c, obs, 4, pendulum_reward(d), pendulum_fell(d) ? RSCA_TERMINATED : 0,
                      act, 1);
    }
    if (s != RSCA_OK) {
        fail(c, "warm-up", s);
        rsca_close(c);
        return 1;
    }
    printf("warm-up: %ld decisions in %.2f s; gating reached (phase %s)\n", decisions,
           now_s() - t0, info.phase == RSCA_PHASE_GATING ? "gating" : "?");

    /* The paced run: three phases of equal length. */
    long total = (long)(seconds * rate + 0.5), per = total / 3 > 0 ? total / 3 : 1;
    struct phase ph[3] = {{.name = "nominal"}, {.name = "shifted"}, {.name = "back"}};
    for (int p = 0; p < 3; p++) ph[p].rtt = malloc(sizeof(double) * (size_t)per + 8);
    double period = 1.0 / rate;
    struct timespec next;
    clock_gettime(CLOCK_MONOTONIC, &next);
    for (long k = 0; k < 3 * per; k++) {
        int p = (int)(k / per);
        if (k == per || k == 2 * per) {
            double f = k == per ? shift : 1.0;
            if (is_gravity) {
                m->opt.gravity[2] = g0 * f;
            } else {
                m->body_mass[body] = mass0 * f;
                for (int i = 0; i < 3; i++) m->body_inertia[3 * body + i] = inertia0[i] * f;
            }
        }
        d->ctrl[0] = act[0];
        pendulum_push(m, d, pole, rate);
        mj_step(m, d);
        pendulum_obs(d, obs);
        float r = pendulum_reward(d);
        int fell = pendulum_fell(d);
        ph[p].ret += r;
        /* Wait for the tick, then send. */
        next.tv_nsec += (long)(period * 1e9);
        while (next.tv_nsec >= 1000000000L) {
            next.tv_nsec -= 1000000000L;
            next.tv_sec++;
        }
        while (clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME, &next, NULL) == EINTR) {
        }
        double a = now_s();
        s = rsca_step(c, obs, 4, r, fell ? RSCA_TERMINATED : 0, act, 1);
        if (s == RSCA_DONE) {
            ph[p].falls++;
            pendulum_reset(m, d);
            pendulum_obs(d, obs);
            s = rsca_reset(c, obs, 4, act, 1);
        }
        double rtt = (now_s() - a) * 1e6;
        if (s != RSCA_OK) {
            fail(c, "step", s);
            rsca_close(c);
            return 1;
        }
        if (rsca_last(c, &info) == RSCA_OK && !info.warming_up) {
            ph[p].steps++;
            ph[p].slow += info.mode == RSCA_MODE_SLOW;
            ph[p].alpha_sum += info.alpha;
            ph[p].misses += info.deadline_missed;
        }
        ph[p].rtt[ph[p].n_rtt++] = rtt;
    }
    s = rsca_close(c);
    if (s != RSCA_OK) fail(NULL, "close", s);

    printf("phase     steps  slow %%  mean a    return  falls  misses  rtt p50 us  rtt p99 us\n");
    for (int p = 0; p < 3; p++) {
        struct phase *q = &ph[p];
        qsort(q->rtt, (size_t)q->n_rtt, sizeof(double), cmp_double);
        double n = q->steps > 0 ? (double)q->steps : 1.0;
        printf("%-8s %6ld %7.1f %8.3f %9.1f %6ld %7ld %11.1f %11.1f\n", q->name, q->steps,
               100.0 * (double)q->slow / n, q->alpha_sum / n, q->ret, q->falls, q->misses,
               quantile(q->rtt, q->n_rtt, 0.5), quantile(q->rtt, q->n_rtt, 0.99));
        free(q->rtt);
    }
    mj_deleteData(d);
    mj_deleteModel(m);
    return s == RSCA_OK ? 0 : 1;
}
