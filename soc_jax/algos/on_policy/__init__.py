"""What option-critic (`algo=option_critic`) and PPOC (`algo=ppoc`) share: their networks and
state, the env step and evaluation trace, the rollout-and-update chunk, and the bootstrap U."""
