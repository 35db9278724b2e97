"""What the gates ask of a checkpoint about its rung, from its manifest, never its stage's name.

The rungs differ in a few recorded facts: the observation window H_o (``n_obs_steps``), the
chunk K (``chunk_size``), the executed horizon H_e (``n_action_steps``), the conditional-VAE
objective (``use_vae`` in the policy config) and aggregation. A checklist item that concerns
"plain BC" or "ACT" is decided by those facts, so a new rung with the same facts is treated
the same without an edit here.
"""

from __future__ import annotations

from ilgate.policies.checkpoint import CheckpointManifest


def uses_vae(m: CheckpointManifest) -> bool:
    """The policy trains with ACT's conditional-VAE objective (what makes ACT more than chunked BC)."""
    return bool(m.policy_config.get("use_vae", False))


def is_plain_bc(m: CheckpointManifest) -> bool:
    """One observation in, one action out, no latent objective (H_o = K = 1, no VAE): the rung
    whose failures chunking is meant to fix (a window model, H_o > 1, is not plain BC)."""
    return m.n_obs_steps == 1 and m.chunk_size == 1 and not uses_vae(m)
