"""The ladder's rungs: stage name -> :class:`ilgate.policies.base.Stage`.

Adding a rung = one module with a Stage and one line here. The order is the ladder's order.
``PARTS`` are trained by the same loop but are not policies (seed 002's world and value models,
which ``ilgate steer`` combines with a rung); ``TRAINABLE`` is both.
"""

from ilgate.policies.act_family import ACT, BC, CHUNKED
from ilgate.policies.base import Stage
from ilgate.policies.diffusion import DIFFUSION
from ilgate.policies.intent import INTENT
from ilgate.policies.steer_models import VALUE_STAGE, WORLD_MODEL_STAGE
from ilgate.policies.window_family import LATENT_FORECAST, WINDOW_BC, WINDOW_MLP

REGISTRY: dict[str, Stage] = {
    "bc": BC,
    "chunked": CHUNKED,
    "act": ACT,
    "diffusion": DIFFUSION,
    "intent": INTENT,
    "window_mlp": WINDOW_MLP,
    "window_bc": WINDOW_BC,
    "latent_forecast": LATENT_FORECAST,
}
STAGES: tuple[str, ...] = tuple(REGISTRY)
PARTS: dict[str, Stage] = {"world_model": WORLD_MODEL_STAGE, "value": VALUE_STAGE}
TRAINABLE: dict[str, Stage] = {**REGISTRY, **PARTS}
STEERED = "steer"  # the stage name of a steered checkpoint (ilgate steer; ilgate.policies.steering)
