# nav.logging.RerunLogger: training scalars + at each evaluation the arena, robot paths and lidar rays -> train.rrd
backend: rerun
