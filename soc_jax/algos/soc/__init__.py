"""The Soft Option Critic (`algo=soc`, the default). Its keys are `config.SOCConfig`."""
