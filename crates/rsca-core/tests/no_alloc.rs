//! The hot path allocates nothing per step once warm: Fast Mode, Slow Mode (CEM) and the
//! online update, counted with a global allocator.

use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicUsize, Ordering};

use rsca_core::ActionSpace;
use rsca_core::agent::{AgentConfig, RscaAgent, StepInput};
use rsca_core::ensemble::{Ensemble, EnsembleConfig};
use rsca_core::gate::GateKind;
use rsca_core::policy::{LPolicy, LinearPolicy};

struct Counting;
static ALLOCS: AtomicUsize = AtomicUsize::new(0);
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, l: Layout) -> *mut u8 {
        ALLOCS.fetch_add(1, Ordering::Relaxed);
        // SAFETY: forwarding to the system allocator with the caller's layout.
        unsafe { System.alloc(l) }
    }
    unsafe fn dealloc(&self, p: *mut u8, l: Layout) {
        // SAFETY: `p` came from `alloc` above with this layout.
        unsafe { System.dealloc(p, l) }
    }
    unsafe fn realloc(&self, p: *mut u8, l: Layout, n: usize) -> *mut u8 {
        ALLOCS.fetch_add(1, Ordering::Relaxed);
        // SAFETY: as for `alloc`/`dealloc`.
        unsafe { System.realloc(p, l, n) }
    }
}
#[global_allocator]
static GLOBAL: Counting = Counting;

fn agent(kind: GateKind, space: ActionSpace, obs_dim: usize) -> RscaAgent {
    let ens = Ensemble::new(obs_dim, space.clone(), false, EnsembleConfig::default()).unwrap();
    let rows = space.encoded_dim();
    let pol = LinearPolicy::new(
        vec![0.1; rows * obs_dim],
        vec![0.0; rows],
        obs_dim,
        space.clone(),
    )
    .unwrap();
    let mut cfg = AgentConfig::default();
    cfg.gate.kind = kind;
    if !space.is_discrete() {
        cfg.task = rsca_core::task::Task::Hopper;
    }
    RscaAgent::new(cfg, obs_dim, space, ens, LPolicy::Linear(pol)).unwrap()
}

fn steps_allocate(a: &mut RscaAgent, obs_dim: usize, warm: usize, measured: usize) -> usize {
    let mut obs = vec![0.01f32; obs_dim];
    obs[0] = 1.2; // a healthy Hopper height; harmless for CartPole
    a.reset(&obs, None).unwrap();
    let mut count = 0;
    for t in 0..warm + measured {
        obs[1] = (t as f32 * 0.1).sin() * 0.05;
        let before = ALLOCS.load(Ordering::Relaxed);
        let d = a
            .step(&StepInput {
                obs: &obs,
                reward: 1.0,
                terminated: false,
                truncated: false,
                difficulty: 1.0,
                client_action: None,
            })
            .unwrap();
        std::hint::black_box(d);
        if t >= warm {
            count += ALLOCS.load(Ordering::Relaxed) - before;
        }
    }
    count
}

#[test]
fn steps_do_not_allocate() {
    for kind in [GateKind::AlwaysFast, GateKind::AlwaysSlow, GateKind::Rsca] {
        let mut a = agent(kind, ActionSpace::Discrete { n: 2 }, 4);
        // Warm = the online window (1,000 transitions) is full, so its buffers have their final
        // size; the 40 measured steps include four online updates.
        assert_eq!(steps_allocate(&mut a, 4, 1010, 40), 0, "{kind:?} CartPole");
        let mut h = agent(kind, ActionSpace::uniform_box(-1.0, 1.0, 3), 11);
        assert_eq!(steps_allocate(&mut h, 11, 1010, 40), 0, "{kind:?} Hopper");
    }
}
