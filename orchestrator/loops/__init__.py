"""The loops on the plant: the closed-loop engine, the inner loop along a campaign, the two-loop run, the open loop."""
