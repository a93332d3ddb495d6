"""True-dynamics forward models (``forward_model=oracle``): gymnasium's equations, batched.

Each oracle maps old observations and actions to the next old observation, f(o_t, a_t) = o_{t+1},
with exactly the integrator gymnasium uses (MountainCar's update, CartPole's Euler step, Acrobot's
single RK4 step of dt = 0.2), so that targets differ from the env only by float rounding.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from typing import Any

import numpy as np
import torch


class MountainCarOracle:
    """MountainCar-v0's true dynamics, from gymnasium's equations: one step in torch, rollouts in numba."""

    force, gravity, max_speed = 0.001, 0.0025, 0.07
    min_position, max_position = -1.2, 0.6
    exact = True  # the true dynamics, for the robust preset's auto settings (GSRL.__init__)

    def __call__(self, obs: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        position, velocity = obs[..., 0], obs[..., 1]
        velocity = velocity + (action.to(obs.dtype) - 1) * self.force
        velocity = velocity - self.gravity * torch.cos(3 * position)
        velocity = velocity.clamp(-self.max_speed, self.max_speed)
        position = (position + velocity).clamp(self.min_position, self.max_position)
        velocity = torch.where((position <= self.min_position) & (velocity < 0), 0.0, velocity)
        return torch.stack([position, velocity], dim=-1)

    def rollout(self, start: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        """The same equations for λ steps, compiled by numba, differentiable w.r.t. ``start``
        through a hand-written backward (adaptation.gradient=full)."""
        return _MountainCarRollout.apply(start, actions)


@functools.cache
def mountain_car_kernels() -> tuple[Callable[..., None], Callable[..., None]]:
    """MountainCar's λ steps and their backward, compiled by numba in each process (~1 s for each
    layout of the arguments seen, e.g. a contiguous or a sliced action array).

    A row's steps are scalar float64 arithmetic in a loop: in numpy each of the ~17 ops per step is a
    separate call over the batch, which made this rollout a fifth of an update (benchmarks/README.md,
    Throughput)."""
    import numba

    f = MountainCarOracle
    force, gravity, max_speed = f.force, f.gravity, f.max_speed
    low, high = f.min_position, f.max_position

    @numba.njit(cache=False)
    def steps(start, actions, out, local):  # pragma: no cover (compiled)
        for b in range(actions.shape[0]):
            x, v = np.float64(start[b, 0]), np.float64(start[b, 1])
            for k in range(actions.shape[1]):
                local[b, k, 0] = 3 * gravity * np.sin(3 * x)  # ∂v'/∂x before the clips
                v = v + (actions[b, k] - 1) * force - gravity * np.cos(3 * x)
                local[b, k, 1] = abs(v) <= max_speed  # velocity inside the speed limit
                v = min(max(v, -max_speed), max_speed)
                x = x + v
                local[b, k, 2] = low <= x <= high  # position inside the box
                x = min(max(x, low), high)
                local[b, k, 3] = not (x <= low and v < 0)  # velocity not zeroed at the left wall
                v = v * local[b, k, 3]
                out[b, k, 0], out[b, k, 1] = x, v

    @numba.njit(cache=False)
    def steps_backward(grad, local, g_start):  # pragma: no cover (compiled)
        for b in range(grad.shape[0]):
            g_x = g_v = 0.0  # gradient w.r.t. the state after step k
            for k in range(grad.shape[1] - 1, -1, -1):
                slope, keep_v, keep_x, moving = local[b, k, 0], local[b, k, 1], local[b, k, 2], local[b, k, 3]
                g_x = keep_x * (g_x + grad[b, k, 0])
                g_v = keep_v * (g_x + moving * (g_v + grad[b, k, 1]))
                g_x = g_x + slope * g_v
            g_start[b, 0], g_start[b, 1] = g_x, g_v

    return steps, steps_backward


class _MountainCarRollout(torch.autograd.Function):
    """MountainCarOracle's λ steps in float64 (numba), with the vector-Jacobian product there too; the
    tensors in and out keep their dtype, and each step's local derivatives stay in numpy for backward."""

    @staticmethod
    def forward(ctx: Any, start: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        out = start.new_empty((*actions.shape, 2))
        ctx.local = np.empty((*actions.shape, 4))
        mountain_car_kernels()[0](start.detach().numpy(), actions.numpy(), out.numpy(), ctx.local)
        return out

    @staticmethod
    def backward(ctx: Any, grad_out: torch.Tensor) -> tuple[torch.Tensor, None]:
        g_start = grad_out.new_empty((len(grad_out), 2))
        mountain_car_kernels()[1](grad_out.numpy(), ctx.local, g_start.numpy())
        return g_start, None


class NumpyOracle:
    """Torch in and out, numpy float64 inside: these tiny element-wise ops cost ~5x less in numpy."""

    exact = True  # the true dynamics, for the robust preset's auto settings (GSRL.__init__)

    def step(self, obs: np.ndarray, action: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def jacobian(self, obs: np.ndarray, action: np.ndarray) -> np.ndarray:
        """∂step/∂obs (B, d, d) by central differences in float64 (2d batched steps): one generic
        backward for every numpy oracle, accurate to ~1e-8 away from the clips."""
        h = 1e-6 * np.maximum(1.0, np.abs(obs))  # (B, d)
        jac = np.empty((*obs.shape, obs.shape[-1]))
        for i in range(obs.shape[-1]):
            delta = np.zeros_like(obs)
            delta[:, i] = h[:, i]
            plus, minus = self.step(obs + delta, action), self.step(obs - delta, action)
            jac[:, :, i] = (plus - minus) / (2 * h[:, i, None])
        return jac

    def __call__(self, obs: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        out = self.step(obs.detach().numpy().astype(np.float64), action.numpy())
        return torch.from_numpy(out).to(obs.dtype)

    def rollout(self, start: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        """λ steps from ``start`` (B, d) through ``actions`` (B, λ): (B, λ, d), differentiable w.r.t.
        ``start`` (adaptation.gradient=full) through the steps' Jacobians."""
        return _NumpyRollout.apply(start, actions, self)


class _NumpyRollout(torch.autograd.Function):
    """A numpy oracle's λ steps; the Jacobians are only computed when ``start`` needs a gradient."""

    @staticmethod
    def forward(ctx: Any, start: torch.Tensor, actions: torch.Tensor, oracle: NumpyOracle) -> torch.Tensor:
        obs, acts = start.detach().numpy().astype(np.float64), actions.numpy()
        out = np.empty((*acts.shape[:2], obs.shape[-1]))
        jacobians = []
        for k in range(acts.shape[1]):
            if ctx.needs_input_grad[0]:
                jacobians.append(oracle.jacobian(obs, acts[:, k]))
            obs = out[:, k] = oracle.step(obs, acts[:, k])
        ctx.jacobians = jacobians
        return torch.from_numpy(out).to(start.dtype)

    @staticmethod
    def backward(ctx: Any, grad_out: torch.Tensor) -> tuple[torch.Tensor, None, None]:
        grad = grad_out.numpy().astype(np.float64)
        g = np.zeros(grad.shape[::2])  # gradient w.r.t. the state after step k: (B, d)
        for k in reversed(range(grad.shape[1])):
            g = np.einsum("bi,bij->bj", g + grad[:, k], ctx.jacobians[k])
        return torch.from_numpy(g).to(grad_out.dtype), None, None


class CartPoleOracle(NumpyOracle):
    """CartPole-v1's dynamics: gymnasium's Euler step (τ = 0.02) of the cart-pole equations."""

    gravity, masscart, masspole, length, force_mag, tau = 9.8, 1.0, 0.1, 0.5, 10.0, 0.02

    def step(self, obs: np.ndarray, action: np.ndarray) -> np.ndarray:
        x, x_dot, theta, theta_dot = np.moveaxis(obs, -1, 0)
        total_mass = self.masspole + self.masscart
        polemass_length = self.masspole * self.length
        force = np.where(action == 1, self.force_mag, -self.force_mag)
        cos, sin = np.cos(theta), np.sin(theta)
        temp = (force + polemass_length * theta_dot**2 * sin) / total_mass
        theta_acc = (self.gravity * sin - cos * temp) / (
            self.length * (4.0 / 3.0 - self.masspole * cos**2 / total_mass)
        )
        x_acc = temp - polemass_length * theta_acc * cos / total_mass
        return np.stack(
            [
                x + self.tau * x_dot,
                x_dot + self.tau * x_acc,
                theta + self.tau * theta_dot,
                theta_dot + self.tau * theta_acc,
            ],
            axis=-1,
        )


class AcrobotOracle(NumpyOracle):
    """Acrobot-v1's dynamics ("book" equations): one RK4 step of dt = 0.2, velocities clipped.

    The old observation (cos θ1, sin θ1, cos θ2, sin θ2, θ̇1, θ̇2) determines the state, and the
    next observation only needs cos/sin of the angles, so angle wrapping never matters.
    """

    dt, m1, m2, l1, lc1, lc2, moi, g = 0.2, 1.0, 1.0, 1.0, 0.5, 0.5, 1.0, 9.8
    max_vel_1, max_vel_2 = 4 * math.pi, 9 * math.pi
    torques = np.array([-1.0, 0.0, 1.0])

    def _derivs(self, s: np.ndarray, torque: np.ndarray) -> np.ndarray:
        m1, m2, l1, lc1, lc2, g = self.m1, self.m2, self.l1, self.lc1, self.lc2, self.g
        t1, t2, dt1, dt2 = np.moveaxis(s, -1, 0)
        d1 = m1 * lc1**2 + m2 * (l1**2 + lc2**2 + 2 * l1 * lc2 * np.cos(t2)) + 2 * self.moi
        d2 = m2 * (lc2**2 + l1 * lc2 * np.cos(t2)) + self.moi
        phi2 = m2 * lc2 * g * np.cos(t1 + t2 - math.pi / 2.0)
        phi1 = (
            -m2 * l1 * lc2 * dt2**2 * np.sin(t2)
            - 2 * m2 * l1 * lc2 * dt2 * dt1 * np.sin(t2)
            + (m1 * lc1 + m2 * l1) * g * np.cos(t1 - math.pi / 2)
            + phi2
        )
        ddt2 = (torque + d2 / d1 * phi1 - m2 * l1 * lc2 * dt1**2 * np.sin(t2) - phi2) / (
            m2 * lc2**2 + self.moi - d2**2 / d1
        )
        ddt1 = -(d2 * ddt2 + phi1) / d1
        return np.stack([dt1, dt2, ddt1, ddt2], axis=-1)

    def step_state(self, s: np.ndarray, action: np.ndarray) -> np.ndarray:
        """One env step on states (θ1, θ2, θ̇1, θ̇2), angles unwrapped. Velocities are clipped to the
        env's box as gymnasium does, but a translated start already beyond it is not pulled back in:
        there the clip would make f flat in μ's velocities and hide how wrong they are."""
        torque = self.torques[np.asarray(action, dtype=np.int64)]
        h = self.dt
        k1 = self._derivs(s, torque)
        k2 = self._derivs(s + h / 2 * k1, torque)
        k3 = self._derivs(s + h / 2 * k2, torque)
        k4 = self._derivs(s + h * k3, torque)
        ns = s + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
        box = np.maximum([self.max_vel_1, self.max_vel_2], np.abs(s[..., 2:]))
        limits = np.concatenate([np.full(s.shape[:-1] + (2,), np.inf), box], -1)
        return np.clip(ns, -limits, limits)

    def step(self, obs: np.ndarray, action: np.ndarray) -> np.ndarray:
        t1 = np.arctan2(obs[..., 1], obs[..., 0])
        t2 = np.arctan2(obs[..., 3], obs[..., 2])
        ns = self.step_state(np.stack([t1, t2, obs[..., 4], obs[..., 5]], axis=-1), action)
        n1, n2 = ns[..., 0], ns[..., 1]
        return np.stack([np.cos(n1), np.sin(n1), np.cos(n2), np.sin(n2), ns[..., 2], ns[..., 3]], axis=-1)


class PendulumOracle(NumpyOracle):
    """Pendulum-v1's dynamics: torque clipped to ±2, semi-implicit Euler step (dt = 0.05), θ̇ clipped to ±8."""

    g, m, length, dt, max_speed, max_torque = 10.0, 1.0, 1.0, 0.05, 8.0, 2.0

    def step(self, obs: np.ndarray, action: np.ndarray) -> np.ndarray:
        theta, speed = np.arctan2(obs[..., 1], obs[..., 0]), obs[..., 2]
        u = np.clip(np.asarray(action, dtype=np.float64)[..., 0], -self.max_torque, self.max_torque)
        accel = 3 * self.g / (2 * self.length) * np.sin(theta) + 3.0 / (self.m * self.length**2) * u
        speed = np.clip(speed + accel * self.dt, -self.max_speed, self.max_speed)
        theta = theta + speed * self.dt
        return np.stack([np.cos(theta), np.sin(theta), speed], axis=-1)


ORACLES = {
    "Pendulum-v1": PendulumOracle,
    "MountainCar-v0": MountainCarOracle,
    "CartPole-v1": CartPoleOracle,
    "Acrobot-v1": AcrobotOracle,
}
