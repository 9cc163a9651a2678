"""The paper's experiment above the graph: plan, runner, statistics, report, band, slip calibration."""
