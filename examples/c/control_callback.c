/*
 * control_callback: rsca inside MuJoCo's control callback (mjcb_control).
 *
 * MuJoCo calls mjcb_control inside every mj_step, after the position and velocity stages and
 * before the actuator forces are computed: the callback sends the state (and the reward of the
 * previous step) to the daemon and writes the answer into d->ctrl. The loop itself is plain
 * mj_step calls, unpaced (as fast as the daemon answers; --steps gated decisions after the
 * session's warm-up, during which the loop leaves the daemon's trainer a millisecond per step
 * once the fit is due), so a MuJoCo program that already
 * has a loop gets rsca by setting one pointer and one flag. The flag: MuJoCo calls the callback
 * in every forward pass, i.e. four times per mj_step with the RK4 integrator this model uses
 * (and once more in mj_forward); the action is held over the step, so only the first call
 * after the loop set `ctl.decide` asks rsca, the others write the held action again. A fall
 * ends the episode: the loop sends the terminal step and resets the model.
 *
 *   rsca serve --instance demo &
 *   make -C examples/c && ./examples/c/control_callback --instance demo --steps 3000
 */
#define _GNU_SOURCE
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include "pendulum.h"

/* The session's warm-up transitions and calibration window. */
#define WARMUP 1000

/* What the callback needs: MuJoCo's callback has no user pointer, hence a static. */
static struct {
    rsca_client *client;
    rsca_status status; /* the last call's; the loop stops on an error */
    int need_reset;     /* the next decision starts an episode */
    int decide;         /* set before each mj_step: its first callback asks rsca */
    float action;       /* the action held over the current step */
    float reward;       /* the reward of the step that led to the current state */
    long slow, gated, warmup, falls;
    int fit_pending; /* the warm-up transitions are in, the fit is not (U is still 0) */
} ctl;

static void rsca_control(const mjModel *m, mjData *d) {
    (void)m;
    if (!ctl.decide || ctl.status != RSCA_OK) {
        d->ctrl[0] = ctl.status == RSCA_OK ? ctl.action : 0.0;
        return;
    }
    ctl.decide = 0;
    float obs[4], act[1] = {0.0f};
    pendulum_obs(d, obs);
    if (ctl.need_reset) {
        ctl.status = rsca_reset(ctl.client, obs, 4, act, 1);
        ctl.need_reset = 0;
    } else {
        ctl.status = rsca_step(ctl.client, obs, 4, ctl.reward, 0, act, 1);
    }
    rsca_info info;
    if (ctl.status == RSCA_OK && rsca_last(ctl.client, &info) == RSCA_OK) {
        if (info.warming_up) {
            ctl.warmup++;
            ctl.fit_pending = info.phase == RSCA_PHASE_WARMUP && info.uncertainty == 0.0 &&
                              ctl.warmup >= WARMUP;
        } else {
            ctl.fit_pending = 0;
            ctl.gated++;
            ctl.slow += info.mode == RSCA_MODE_SLOW;
        }
    }
    ctl.action = ctl.status == RSCA_OK ? act[0] : 0.0f;
    d->ctrl[0] = ctl.action;
}

int main(int argc, char **argv) {
    const char *instance = "default";
    const char *xml = RSCA_EXAMPLE_DIR "/inverted_pendulum.xml";
    long steps = 3000;
    for (int i = 1; i + 1 < argc; i += 2) {
        if (!strcmp(argv[i], "--instance")) instance = argv[i + 1];
        else if (!strcmp(argv[i], "--steps")) steps = atol(argv[i + 1]);
        else if (!strcmp(argv[i], "--xml")) xml = argv[i + 1];
    }
    mjModel *m = pendulum_load(xml, 100.0);
    if (!m) return 1;
    mjData *d = mj_makeData(m);
    int pole = mj_name2id(m, mjOBJ_BODY, "pole");

    char spec[1024];
    pendulum_spec(spec, sizeof spec, WARMUP, WARMUP, 5000, 1);
    rsca_status s = rsca_client_connect(instance, spec, NULL, &ctl.client);
    if (s != RSCA_OK) {
        char msg[512];
        rsca_last_error(NULL, msg, sizeof msg);
        fprintf(stderr, "connect: %s: %s\n", rsca_status_name(s), msg);
        return 1;
    }
    pendulum_reset(m, d);
    ctl.need_reset = 1;
    mjcb_control = rsca_control;
    struct timespec t0, t1;
    clock_gettime(CLOCK_MONOTONIC, &t0);
    while (ctl.gated < steps && ctl.status == RSCA_OK) {
        clock_gettime(CLOCK_MONOTONIC, &t1);
        if (t1.tv_sec - t0.tv_sec > 120) {
            fprintf(stderr, "still warming up after 120 s\n");
            break;
        }
        /* The fit runs on the daemon's idle-priority trainer thread: leave it a core. */
        if (ctl.fit_pending) nanosleep(&(struct timespec){0, 1000000}, NULL);
        pendulum_push(m, d, pole, 100.0);
        ctl.decide = 1;
        mj_step(m, d); /* calls rsca_control (which decides once), then integrates */
        ctl.reward = pendulum_reward(d);
        if (pendulum_fell(d)) {
            /* The terminal transition, outside the callback (no action is needed). */
            float obs[4];
            pendulum_obs(d, obs);
            ctl.status = rsca_step(ctl.client, obs, 4, ctl.reward, RSCA_TERMINATED, NULL, 0);
            if (ctl.status == RSCA_DONE) ctl.status = RSCA_OK;
            ctl.falls++;
            pendulum_reset(m, d);
            ctl.need_reset = 1;
        }
    }
    mjcb_control = NULL;
    if (ctl.status != RSCA_OK) {
        char msg[512];
        rsca_last_error(ctl.client, msg, sizeof msg);
        fprintf(stderr, "rsca: %s: %s\n", rsca_status_name(ctl.status), msg);
    }
    rsca_close(ctl.client);
    printf("control_callback: %ld warm-up decisions, then %ld gated ones (Slow Mode %.1f %%), "
           "%ld falls\n",
           ctl.warmup, ctl.gated,
           ctl.gated ? 100.0 * (double)ctl.slow / (double)ctl.gated : 0.0, ctl.falls);
    mj_deleteData(d);
    mj_deleteModel(m);
    return ctl.status == RSCA_OK ? 0 : 1;
}
