"""Typed per-env settings: data budgets (the paper's Table 3) and world-model / PPO defaults
(the paper's Table 4, adjusted where measurement says so; see the README)."""

from __future__ import annotations

from dataclasses import dataclass

from vmavc.envs.pixels import check_env_name


@dataclass(frozen=True)
class EnvSettings:
    name: str
    #: real data budget of the collect stage: either a number of episodes or of steps
    collect_episodes: int | None
    collect_steps: int | None
    #: share of episodes held out for testing (the paper's train/test split)
    test_fraction: float
    #: discount of the controller's return (Table 4)
    gamma: float
    #: does the reward vary (so the MDN-RNN must predict it)? Else ``constant_reward`` is used.
    predict_reward: bool
    constant_reward: float = 0.0
    #: the env's solved threshold / episode limit, for reports
    max_episode_steps: int = 200
    #: the collect stage's default policy ("mix:P": scripted with probability P per episode, else random)
    collect_policy: str = "random"
    #: MDN-RNN defaults (Table 4 and the penetration row: beta2, batch size)
    mdn_beta_done: float = 1.0
    mdn_batch_size: int = 64
    mdn_done_pos_weight: float = 10.0
    #: MDN-RNN epochs: a first training, and a round's fine-tuning of the previous round's model
    mdn_epochs: int = 40
    mdn_round_epochs: int = 20
    #: a separate MDN-RNN reward head for episode-ending steps (for rewards paid at the end)
    terminal_reward: bool = False
    #: width of an MLP for the MDN-RNN's done and reward heads (0 = linear heads)
    mdn_head_hidden: int = 0
    #: the MDN-RNN's done and reward heads read z_{t+1} as well as h_t
    mdn_heads_see_next: bool = False
    #: MDN-RNN trained on z sampled from the VAE's posterior (World Models) or on its mean
    mdn_sample_z: bool = True
    #: VAE: passes over the training frames
    vae_epochs: int = 5
    #: VAE: power of the colour-rarity weighting of the reconstruction error (0 = the paper's plain sum)
    vae_colour_weight: float = 0.0
    #: iterative training (World Models' section 5): rounds of ``round_episodes`` real episodes
    #: collected by the latest controller (epsilon-random), then M, AVF and C retrained; the
    #: first collection is shortened so that the budget ``collect_episodes`` stays the paper's
    rounds: int = 0
    round_episodes: int = 0
    round_epsilon: float = 0.2
    #: PPO defaults: controller hidden width (0 = the paper's single linear layer), dream steps
    controller_width: int = 0
    ppo_total_steps: int = 1_000_000
    #: dream steps of a round's controller, which goes on from the previous round's (None = ppo_total_steps)
    ppo_round_steps: int | None = None
    #: controllers of the pipeline's last controller stage (>1: an ensemble, PPOConfig.controllers)
    final_controllers: int = 1
    #: the dream's pessimism about failure endings (DreamVecEnv's failure_hazard; 1 = as fitted)
    dream_failure_hazard: float = 1.0
    #: the dream's strictness about success endings (DreamVecEnv's success_hazard; 1 = as fitted)
    dream_success_hazard: float = 1.0


ENV_SETTINGS: dict[str, EnvSettings] = {
    "cartpole": EnvSettings("cartpole", 2000, None, 0.25, 0.95, False, 1.0, 200),
    "mountaincar": EnvSettings("mountaincar", None, 20_000, 0.2, 0.99, True, 0.0, 200),
    "acrobot": EnvSettings("acrobot", None, 30_000, 1 / 6, 0.99, False, -1.0, 500),
    # half scripted, half random episodes, so that the data shows successes as well as failures;
    # then 5 rounds of 100 controller episodes show M each controller's own mistakes (measurements
    # behind each choice: README, "The penetration mission"); the agent's view is preset ego4zt;
    # the controller's dream is pessimistic about failures (failure_hazard 4: its done head
    # under-rates the rare shot-downs inside engagement circles, ``make hazard``); the last
    # controller is an ensemble of 5 trained with their own PPO seeds (one PPO draw moves the
    # success rate by up to 5 points; the ensemble's is its members' average)
    "penetration": EnvSettings(
        "penetration", 1000, None, 0.2, 0.99, True, 0.0, 400, "mix:0.5", mdn_beta_done=2.5, mdn_batch_size=128,
        mdn_done_pos_weight=1.0, mdn_epochs=200, mdn_round_epochs=60, terminal_reward=True, mdn_head_hidden=128,
        mdn_heads_see_next=True,
        vae_colour_weight=0.5, vae_epochs=20,
        rounds=5, round_episodes=100, controller_width=64,
        ppo_total_steps=2_000_000, ppo_round_steps=1_000_000, dream_failure_hazard=4.0, final_controllers=5,
    ),
}


def env_settings(name: str) -> EnvSettings:
    return ENV_SETTINGS[check_env_name(name)]
