"""What every TIC node process shares: start-up and shut-down (tic_common.node_main)."""
