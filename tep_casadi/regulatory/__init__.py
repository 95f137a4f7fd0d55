"""Ricker's (1996) decentralized regulatory control of the Tennessee Eastman process."""
