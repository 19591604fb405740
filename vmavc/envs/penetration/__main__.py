"""``python -m vmavc.envs.penetration``: fly one episode yourself (needs a display)."""

from vmavc.envs.penetration.play import play

if __name__ == "__main__":
    play()
