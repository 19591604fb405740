"""The models: V (VAE), M (MDN-RNN), AVF (attention value function), C (controller); each
module owns its loss."""

from vmavc.models.avf import AVF, MLPCritic
from vmavc.models.controller import Controller, ControllerEnsemble, load_controller
from vmavc.models.mdnrnn import MDNRNN, gmm_log_prob, mdn_loss, sample_next
from vmavc.models.vae import VAE, vae_loss

__all__ = ["AVF", "MDNRNN", "VAE", "Controller", "ControllerEnsemble", "MLPCritic", "gmm_log_prob", "load_controller",
           "mdn_loss", "sample_next", "vae_loss"]
