"""The demos: offline (the error model without ROS), cell (`make demo`: the simulated UR3 cell end
to end as processes, with its report) and fleet (two cells into one PostgreSQL history)."""
