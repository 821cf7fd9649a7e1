"""The Soft Option Critic (`algo=soc`, the default). Its keys are the flat fields of
`soc_jax.config.Config`, not a section of their own."""
