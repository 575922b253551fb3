/*
 * What the two C examples share: gymnasium's InvertedPendulum in MuJoCo, its rsca session
 * spec (a linear L-layer, the learned planning task), its observation, reward, termination,
 * and the random pushes that keep the states varied.
 */
#ifndef RSCA_EXAMPLE_PENDULUM_H
#define RSCA_EXAMPLE_PENDULUM_H

#include <math.h>
#include <stdint.h>
#include <stdio.h>

#include <mujoco/mujoco.h>

#include "rsca.h"

#ifndef RSCA_EXAMPLE_DIR
#define RSCA_EXAMPLE_DIR "."
#endif

/* The L-layer: an LQR gain of the model linearised upright at 100 Hz (Q = diag(1, 10, 0.1,
 * 0.1), R = 1), a = clip(W·s, ±3) with s = [x, θ, ẋ, θ̇]. It balances the pole at g = 9.81
 * and lets it fall every few seconds at 4 × g. */
static const float PENDULUM_W[4] = {0.9f, 8.0f, 1.15f, 1.25f};

/* The pole falls (the episode terminates) beyond this angle, radians (InvertedPendulum-v5). */
#define PENDULUM_MAX_ANGLE 0.2

/* The session spec in JSON: 4 observation floats, Box(1) in [-3, 3], the learned planning
 * task (the ensemble also predicts the reward the loop sends), the linear L-layer, and the
 * warm-up and calibration window given. Returns the length written, as snprintf. */
static int pendulum_spec(char *buf, size_t len, unsigned warmup, unsigned calibration,
                         unsigned deadline_us, unsigned long seed) {
    return snprintf(buf, len,
                    "{\"obs_dim\": 4,"
                    " \"action\": {\"kind\": \"box\", \"low\": [-3], \"high\": [3]},"
                    " \"task\": \"learned\","
                    " \"l_layer\": {\"linear\": {\"weights\": [%g, %g, %g, %g], \"bias\": [0]}},"
                    " \"warmup_steps\": %u, \"calibration_steps\": %u,"
                    " \"deadline_us\": %u, \"seed\": %lu}",
                    PENDULUM_W[0], PENDULUM_W[1], PENDULUM_W[2], PENDULUM_W[3], warmup,
                    calibration, deadline_us, seed);
}

/* A small deterministic generator (xorshift64*) and a normal deviate (Box–Muller). */
static uint64_t pendulum_rng = 0x9e3779b97f4a7c15ull;
static double pendulum_uniform(void) {
    pendulum_rng ^= pendulum_rng >> 12;
    pendulum_rng ^= pendulum_rng << 25;
    pendulum_rng ^= pendulum_rng >> 27;
    return (double)((pendulum_rng * 2685821657736338717ull) >> 11) * (1.0 / 9007199254740992.0);
}
static double pendulum_normal(void) {
    double u = pendulum_uniform(), v = pendulum_uniform();
    return sqrt(-2.0 * log(u + 1e-300)) * cos(6.283185307179586 * v);
}

/* The model at `rate` Hz: one mj_step per control step. NULL (and a message) on failure. */
static mjModel *pendulum_load(const char *xml, double rate) {
    char err[1000] = "";
    mjModel *m = mj_loadXML(xml, NULL, err, sizeof err);
    if (!m) {
        fprintf(stderr, "mj_loadXML(%s): %s\n", xml, err);
        return NULL;
    }
    m->opt.timestep = 1.0 / rate;
    return m;
}

/* gymnasium's reset: qpos and qvel uniform in ±0.01. */
static void pendulum_reset(const mjModel *m, mjData *d) {
    mj_resetData(m, d);
    for (int i = 0; i < m->nq; i++) d->qpos[i] = 0.02 * pendulum_uniform() - 0.01;
    for (int i = 0; i < m->nv; i++) d->qvel[i] = 0.02 * pendulum_uniform() - 0.01;
    mj_forward(m, d);
}

/* s = [x, θ, ẋ, θ̇] as floats. */
static void pendulum_obs(const mjData *d, float obs[4]) {
    obs[0] = (float)d->qpos[0];
    obs[1] = (float)d->qpos[1];
    obs[2] = (float)d->qvel[0];
    obs[3] = (float)d->qvel[1];
}

/* The reward the session learns: 1 upright, falling to 0 at the termination angle. */
static float pendulum_reward(const mjData *d) {
    double r = d->qpos[1] / PENDULUM_MAX_ANGLE;
    return (float)(1.0 - r * r);
}

static int pendulum_fell(const mjData *d) {
    return !isfinite(d->qpos[1]) || fabs(d->qpos[1]) > PENDULUM_MAX_ANGLE;
}

/* A random horizontal push on the pole, N(0, 2 N) at 100 Hz (σ scaled with √(rate/100), so
 * that the pushes' effect per second does not depend on the rate). */
static void pendulum_push(const mjModel *m, mjData *d, int pole, double rate) {
    (void)m;
    d->xfrc_applied[6 * pole + 0] = 2.0 * sqrt(rate / 100.0) * pendulum_normal();
}

#endif
