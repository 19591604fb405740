"""vmavc: VMAV-C, model-based reinforcement learning from pixels.

V (a convolutional VAE) compresses rendered frames into latents z, M (an MDN-RNN) learns the
dynamics in latent space and serves as a "dream" environment, AVF (an attention-based value
function over MDN-RNN hidden states) is the critic, and C (a controller) is trained with PPO
inside the dream, then evaluated in the real environment.

Importing ``vmavc`` registers its gymnasium environments (``vmavc/Penetration-v0``,
``vmavc/Dream-v0``).
"""

from vmavc.envs import register_envs
from vmavc.errors import VmavcError
from vmavc.version import __version__

register_envs()

__all__ = ["VmavcError", "__version__", "register_envs"]
