"""Goal-conditioned behaviour cloning: the actor of stable CRL trained on relabelled goals alone; no critic."""

from __future__ import annotations

import torch

from crl.baselines.losses import weighted_bc_loss
from crl.module import _TRAIN_STREAM, GoalConditionedModule


class GCBC(GoalConditionedModule):
    """max E[log pi(a | s, g)] over the data's (s, a) and relabelled future goals g, with D5's random crop on the
    inputs. The same actor, data and evaluation as stable CRL with lambda = 1, without building or paying for a
    critic."""

    checkpoint_monitor = "val/actor/bc_loss"

    def compute_loss(self, batch: dict[str, torch.Tensor], generator: torch.Generator
                     ) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        obs, goal = self.bc_inputs(batch["observation"], batch["goal"], generator)
        loss, metrics = weighted_bc_loss(self.actor.log_prob(self.actor(obs, goal), batch["action"]))
        return loss, metrics | {"actor/loss": loss.detach()}

    def training_step(self, batch: dict[str, torch.Tensor], batch_idx: int) -> None:
        opt = self.optimizers()
        loss, metrics = self.compute_loss(self.prepare_batch(batch), self._generator(_TRAIN_STREAM, self.global_step))
        opt.zero_grad(set_to_none=True)
        self.manual_backward(loss)
        opt.step()
        self.update_actor_average()
        self.log_dict({f"train/{k}": v for k, v in metrics.items()}, on_step=True, on_epoch=False)
        self.log("loss/actor", loss.detach(), prog_bar=True, on_step=True, on_epoch=False, logger=False)

    def validation_step(self, batch: dict[str, torch.Tensor], batch_idx: int) -> None:
        b = self.prepare_batch(batch)
        self.log("val/actor/bc_loss", self.held_out_bc_loss(b), on_step=False, on_epoch=True,
                 batch_size=b["action"].shape[0], sync_dist=True)

    def configure_optimizers(self):
        from crl.perf import adam_kwargs

        return torch.optim.Adam(self.actor.parameters(), lr=self.algo.actor_lr, **adam_kwargs(self.perf))
