"""Policies named by a spec string, for the collector and the references:

``random``                         uniform actions, reseeded per episode
``sticky:K``                       uniform actions, each held for K steps on average
``scripted``                       the env's reference policy on the true state (where its spec has one)
``mix:P``                          per episode, ``scripted`` with probability P, else ``random``
``controller:DIR[:EPSILON]``       the trained agent in DIR (a checkpoint folder), with
                                   probability EPSILON of a uniform random action
``shielded:DIR[:EPSILON]``         the same agent acting through the shield DIR's run evaluates
                                   with (its saved config.json's --eval.shield-*)
"""

from __future__ import annotations

from vmavc.agents.agent import ControllerPolicy
from vmavc.config import parse_policy, saved_shield_settings
from vmavc.envs.episodes import BatchPolicy, MixPolicy, RandomPolicy, ReferencePolicy
from vmavc.envs.registry import get_spec


def make_policy(spec: str, env: str, n_actions: int) -> BatchPolicy:
    """Build a one-slot policy from its spec string (see the module docstring; parsed by
    :func:`vmavc.config.parse_policy`)."""
    kind, arg, eps = parse_policy(spec, env)
    if kind == "random":
        return RandomPolicy(n_actions)
    if kind == "sticky":
        return RandomPolicy(n_actions, hold=arg)
    if kind == "scripted":
        return ReferencePolicy(get_spec(env).reference)
    if kind == "mix":
        return MixPolicy(arg, ReferencePolicy(get_spec(env).reference), RandomPolicy(n_actions))
    shield = saved_shield_settings(arg) if kind == "shielded" else None
    return ControllerPolicy(arg, epsilon=eps, n_actions=n_actions, env=env, shield=shield)
