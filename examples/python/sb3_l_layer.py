"""A stable-baselines3 policy as the daemon's own L-layer: PPO trained briefly on gymnasium
CartPole-v1 (or loaded), exported to ONNX (the deterministic policy's logits), and run inside
the daemon (``l_layer="ppo_cartpole.onnx"``: tract evaluates it, no Python on the hot path)
through a shift 9.8 → ``--g`` → 9.8 m/s² of gravity (and ``--force`` × the push force in the
shifted phase). Prints per phase the Slow-Mode share, mean α and the return.

Not part of the test suite (torch is too big for CI; the tests cover the ONNX L-layer with
small files built by the ``onnx`` package). Its dependencies are an extra of the package::

    pip install "./bindings/python[sb3]"
    python examples/python/sb3_l_layer.py                     # train 30,000 steps, run
    python examples/python/sb3_l_layer.py --model ppo.zip     # train once, then reuse
    python examples/python/sb3_l_layer.py --g 20 --force 0.5 --episodes 10
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

import rsca
import rsca.gymnasium as rg
from rsca import _rsca, shift
from rsca.phases import PHASES, PhaseTally


def export_logits(model: Any, path: Path) -> None:
    """Writes the policy's deterministic head as ONNX: obs ``[1, 4]`` → logits ``[1, 2]``
    (features → actor MLP → action net; its argmax is ``model.predict(deterministic=True)``)."""
    import torch

    policy = model.policy.to("cpu").eval()

    class Logits(torch.nn.Module):
        def __init__(self) -> None:
            super().__init__()
            self.policy = policy

        def forward(self, obs: torch.Tensor) -> torch.Tensor:
            features = self.policy.extract_features(obs, self.policy.pi_features_extractor)
            return self.policy.action_net(self.policy.mlp_extractor.forward_actor(features))

    dummy = torch.zeros(1, 4, dtype=torch.float32)
    kw: dict[str, Any] = {"input_names": ["obs"], "output_names": ["logits"], "opset_version": 17}
    try:  # the TorchScript exporter needs no onnxscript; newer torch may have only dynamo
        torch.onnx.export(Logits(), (dummy,), str(path), dynamo=False, **kw)
    except (TypeError, RuntimeError, ImportError):
        torch.onnx.export(Logits(), (dummy,), str(path), dynamo=True, **kw)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--timesteps", type=int, default=30_000, help="PPO training steps")
    ap.add_argument("--model", type=Path, default=None, help="a PPO .zip: loaded if it exists")
    ap.add_argument("--episodes", type=int, default=5, help="episodes per phase")
    ap.add_argument("--g", type=float, default=15.0, help="gravity of the shifted phase")
    ap.add_argument("--force", type=float, default=1.0, help="force multiplier when shifted")
    a = ap.parse_args()
    try:
        import torch  # noqa: F401
        from stable_baselines3 import PPO
    except ImportError:
        print('this example needs its extra: pip install "./bindings/python[sb3]"', file=sys.stderr)
        return 1
    env = gym.make("CartPole-v1")
    if a.model is not None and a.model.exists():
        model = PPO.load(str(a.model), device="cpu")
        print(f"loaded {a.model}")
    else:
        model = PPO("MlpPolicy", env, seed=0, verbose=0, device="cpu")
        model.learn(total_timesteps=a.timesteps)
        print(f"trained PPO for {a.timesteps} steps")
        if a.model is not None:
            model.save(str(a.model))
    with tempfile.TemporaryDirectory() as tmp:
        onnx_path = Path(tmp) / "ppo_cartpole.onnx"
        export_logits(model, onnx_path)
        # The exported head agrees with SB3's own deterministic action.
        rng = np.random.default_rng(0)
        probe = rng.uniform(-0.2, 0.2, (200, 4)).astype(np.float32)
        sb3 = model.predict(probe, deterministic=True)[0]
        print(f"exported {onnx_path.name}: {onnx_path.stat().st_size} bytes")
        return run(env, onnx_path, sb3, probe, a)


def run(env: Any, onnx_path: Path, sb3: np.ndarray, probe: np.ndarray, a: Any) -> int:
    base = env.unwrapped
    g0, f0 = base.gravity, base.force_mag
    gravity = {"nominal": g0, "shifted": a.g, "back": g0}
    force = {"nominal": f0, "shifted": f0 * a.force, "back": f0}
    tally = PhaseTally()
    returns: dict[str, float | int | str] = {}
    instance = _rsca.random_instance("sb3")
    with (
        rsca.Daemon(instance),
        rsca.Client.for_env(
            env, instance=instance, l_layer=onnx_path, warmup_steps=1000, timeout=60.0
        ) as c,
    ):
        # The daemon's ONNX L-layer acts like SB3 itself: compare on probe states (the gate
        # is not consulted yet during the warm-up, so every reply is the L-layer's action).
        agree = 0
        for obs, want in zip(probe[:50], sb3[:50], strict=True):
            agree += int(c.reset(obs) == int(want))
        print(f"daemon's ONNX L-layer = SB3 predict on {agree}/50 probe states")
        done = rg.warm_up(env, c, 1000, difficulty=g0)
        print(f"warm-up: {done} transitions at g = {g0}, ensemble fitted")
        for phase in PHASES:
            shift.set_cartpole_gravity(env, gravity[phase])
            base.force_mag = force[phase]
            eps = [
                rg.run_episode(env, c, seed=100 + k, difficulty=gravity[phase])
                for k in range(a.episodes)
            ]
            for e in eps:
                tally.record_episode(phase, e)
            returns[phase] = float(np.mean([e.ret for e in eps]))
    labels = {p: f"g {gravity[p]:g}, force {force[p]:g}" for p in PHASES}
    print(tally.table(labels=labels, extra={"return": returns}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
