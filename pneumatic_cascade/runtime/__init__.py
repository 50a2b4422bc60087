"""ROS glue shared by the nodes, one module per concern: parameters, clocks, subscriptions,
statistics, diagnostics and logging, the steady loop, the process main()."""
