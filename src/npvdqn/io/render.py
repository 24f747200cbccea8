"""Drawings of a saved agent's greedy episode as an animated GIF (`npvdqn render`).

The gridworld is drawn as its grid with the goal, the agent and the path walked so far; CartPole
as the track, the cart and the pole. Frames are drawn with Pillow, which also writes the GIF;
long episodes are drawn every n-th step so that a GIF has at most `max_frames` frames. Only this
module draws: the trainer never imports it.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
from PIL import Image, ImageDraw

from npvdqn.runners import env_for
from npvdqn.runners.greedy import GreedyCarry

MAX_FRAMES = 300
BACKGROUND = (250, 250, 250)
INK = (40, 40, 40)
AGENT = (31, 119, 180)
GOAL = (214, 39, 40)
PATH = (120, 170, 220)


def frame_steps(length: int, max_frames: int = MAX_FRAMES) -> np.ndarray:
    """The steps drawn: 0 … length every n-th step, always with the last one."""
    stride = max(1, math.ceil((length + 1) / max_frames))
    steps = np.arange(0, length + 1, stride)
    if steps[-1] != length:
        steps = np.append(steps[: max_frames - 1], length)
    return steps


def gridworld_frame(states, rewards, t: int, *, half_width: int, num_goals: int,
                    cell: int = 30) -> Image.Image:
    """The grid at step t: the goal (red square), the path so far (blue line), the agent."""
    side = 2 * half_width + 1
    top = 22
    image = Image.new("RGB", (side * cell, side * cell + top), BACKGROUND)
    draw = ImageDraw.Draw(image)

    def centre(xy):  # grid (x, y), y up -> pixel centre
        return ((xy[0] + half_width + 0.5) * cell, top + (half_width - xy[1] + 0.5) * cell)

    for i in range(side + 1):
        draw.line([(i * cell, top), (i * cell, top + side * cell)], fill=(210, 210, 210))
        draw.line([(0, top + i * cell), (side * cell, top + i * cell)], fill=(210, 210, 210))
    goal_signs = np.array([[-1, 1], [1, 1], [1, -1], [-1, -1]])
    gx, gy = centre(goal_signs[int(states.goal_index[t])] * half_width)
    r = cell * 0.4
    draw.rectangle([gx - r, gy - r, gx + r, gy + r], fill=GOAL)
    path = [centre(p) for p in np.asarray(states.position[: t + 1])]
    if len(path) > 1:
        draw.line(path, fill=PATH, width=3)
    ax, ay = path[-1]
    r = cell * 0.3
    draw.ellipse([ax - r, ay - r, ax + r, ay + r], fill=AGENT)
    text = (f"step {t}  goals {int(states.goals_collected[t])}/{num_goals}  "
            f"return {float(np.sum(rewards[:t])):.1f}")
    draw.text((4, 5), text, fill=INK)
    return image


def cartpole_frame(states, t: int, *, x_threshold: float, pole_length: float,
                   width: int = 360, height: int = 200) -> Image.Image:
    """The cart at its position and the pole at its angle (0 = upright), step t."""
    image = Image.new("RGB", (width, height), BACKGROUND)
    draw = ImageDraw.Draw(image)
    scale = width / (2 * x_threshold * 1.2)  # pixels per metre
    ground = height - 40
    draw.line([(0, ground), (width, ground)], fill=INK, width=2)
    for edge in (-x_threshold, x_threshold):
        px = width / 2 + edge * scale
        draw.line([(px, ground - 8), (px, ground + 8)], fill=GOAL, width=2)
    x, theta = float(states.x[t]), float(states.theta[t])
    cx = width / 2 + x * scale
    cart_w, cart_h = 40, 22
    draw.rectangle([cx - cart_w / 2, ground - cart_h, cx + cart_w / 2, ground], fill=INK)
    pivot = (cx, ground - cart_h)
    tip = (cx + 2 * pole_length * scale * math.sin(theta),
           pivot[1] - 2 * pole_length * scale * math.cos(theta))
    draw.line([pivot, tip], fill=(202, 152, 101), width=7)
    draw.ellipse([cx - 4, pivot[1] - 4, cx + 4, pivot[1] + 4], fill=AGENT)
    draw.text((6, 6), f"step {t}  x {x:+.2f} m  angle {math.degrees(theta):+.1f} deg",
              fill=INK)
    return image


def render_gif(config, rollout: GreedyCarry, out: str | Path, *,
               max_frames: int = MAX_FRAMES) -> int:
    """Draw the recorded episode (`policy.greedy_rollout`) into the GIF file `out`; returns
    the number of frames."""
    _, env_params = env_for(config)
    length = int(rollout.length)
    states = rollout.trace.env_states
    steps = frame_steps(length, max_frames)
    if config.env == "gridworld":
        frames = [gridworld_frame(states, np.asarray(rollout.trace.rewards), int(t),
                                  half_width=int(env_params.half_width),
                                  num_goals=int(env_params.num_goals)) for t in steps]
        milliseconds = 120
    else:
        frames = [cartpole_frame(states, int(t), x_threshold=float(env_params.x_threshold),
                                 pole_length=float(env_params.length)) for t in steps]
        milliseconds = max(20, round(1000 * float(env_params.tau) * (steps[1] - steps[0])
                                     if len(steps) > 1 else 20))
    durations = [milliseconds] * (len(frames) - 1) + [1500]  # hold the last frame
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    frames[0].save(out, save_all=True, append_images=frames[1:], duration=durations, loop=0,
                   optimize=False)
    return len(frames)
