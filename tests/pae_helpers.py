"""A plain jitted optax step for the PAE overfitting tests: ``training.make_train_step`` (the step ``fit`` runs)
without a dropout key, its loss folded into the aux dict."""

from __future__ import annotations

import jax
import optax

from pomp_jax.training import make_train_step


def adam_step(loss_fn, optimizer: optax.GradientTransformation):
    """Jitted step(params, opt_state, batch) -> (params, opt_state, {loss, aux...}) for a training-style loss."""
    train_step = make_train_step(loss_fn, optimizer)

    @jax.jit
    def step(params, opt_state, batch):
        params, opt_state, loss, aux = train_step(params, opt_state, batch, None)
        return params, opt_state, dict(aux, loss=loss)

    return step
