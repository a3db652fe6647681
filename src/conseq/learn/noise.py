"""Exploration noise: white (independent per step) or colored (correlated over an episode).

SAC explores by sampling u = mean + std * eps with eps standard normal. Colored noise replaces
the independent eps of successive steps by a sequence whose power spectrum falls as 1/f^beta
(beta = 1: pink noise), which Eberhard et al. (ICLR 2023, "Pink noise is all you need") found a
better default for continuous control: successive actions point the same way more often, so the
arm travels instead of jittering. Each sequence has unit variance per entry, so the policy's std
keeps its meaning.
"""

from __future__ import annotations

import torch
from torch import Tensor


def colored_noise(beta: float, steps: int, dims: int, generator: torch.Generator) -> Tensor:
    """A (steps, dims) sequence of unit-variance Gaussian noise with power spectrum ~ 1/f^beta.

    Built in the frequency domain: complex Gaussian amplitudes scaled by f^(-beta/2), the
    zero frequency set to the lowest one's scale, transformed back and standardised per column
    (beta = 0 gives white noise).
    """
    freqs = torch.fft.rfftfreq(steps)
    freqs[0] = freqs[1] if steps > 1 else 1.0
    scale = freqs.pow(-beta / 2.0)
    real = torch.randn((dims, len(freqs)), generator=generator, device=generator.device)
    imag = torch.randn((dims, len(freqs)), generator=generator, device=generator.device)
    signal = torch.fft.irfft(torch.complex(real, imag) * scale.to(real.device), n=steps)
    signal = signal - signal.mean(dim=1, keepdim=True)
    signal = signal / signal.std(dim=1, keepdim=True).clamp_min(1e-8)
    return signal.T.contiguous()


class EpisodeNoise:
    """Per-agent noise sequences of one episode each, redrawn when an agent's episode starts.

    ``beta`` 0 is white noise drawn step by step (no stored sequence); beta > 0 stores a
    (P, steps, dims) sequence and hands out row ``elapsed`` of it.
    """

    def __init__(self, beta: float, num_agents: int, steps: int, dims: int) -> None:
        self.beta, self.steps, self.dims = beta, steps, dims
        self.sequences = torch.zeros(num_agents, steps, dims)

    @property
    def colored(self) -> bool:
        return self.beta > 0

    def restart(self, agents, generators: list[torch.Generator]) -> None:
        """New sequences for ``agents`` (indices), each from its agent's generator."""
        if not self.colored:
            return
        for i in agents:
            self.sequences[i] = colored_noise(self.beta, self.steps, self.dims, generators[i]).cpu()

    def at(self, elapsed: Tensor) -> Tensor:
        """Each agent's noise (P, dims) for its step ``elapsed`` (P,) of the episode."""
        rows = torch.arange(len(self.sequences))
        return self.sequences[rows, elapsed.clamp_max(self.steps - 1)]
