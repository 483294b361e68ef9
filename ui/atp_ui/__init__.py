"""The latent tuning page (`atp-ui up`): a browser page, served by viser, that plans through the atp
service as the user drags the motion type `c`, the shape code `z` and the goal. A client of the service
(and of the simulator when one is alive), never a planner: it imports atp_client, not atp or torch."""
