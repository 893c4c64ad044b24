"""Checks that a model's codec is really on the path from its input to its detection head."""

from __future__ import annotations

import torch


def assert_codec_on_path(hypes: dict) -> None:
    """Build the hypes' model and check, on the first training batch, both directions.

    Backward: the task loss alone (the codec's own losses left out) gives every codec
    parameter a non-zero gradient. Forward: with every codec slot's output replaced by
    zeros, the head's ``psm`` changes.
    """
    from revqom_plugin.opencood.builder import build_model
    from revqom_plugin.opencood.slots import codec_slots
    from revqom_plugin.opencood.stack import create_opencood_loss

    from .batches import first_batch

    model = build_model(hypes)
    slots = codec_slots(model)
    assert slots, "the model has no codec slot"
    batch = first_batch(hypes)["ego"]
    model.train()
    task_loss = create_opencood_loss(hypes)(model(batch), batch["label_dict"])
    task_loss.backward()
    for slot in slots:
        for name, parameter in slot.codec.named_parameters():
            assert parameter.grad is not None and float(parameter.grad.abs().sum()) > 0, name
    model.eval()
    with torch.no_grad():
        reference = model(batch)["psm"]
        hooks = [slot.register_forward_hook(lambda module, args, output: torch.zeros_like(output)) for slot in slots]
        zeroed = model(batch)["psm"]
    for hook in hooks:
        hook.remove()
    assert not torch.allclose(reference, zeroed), "the head's output does not depend on the codec's"
