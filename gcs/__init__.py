"""The ground side: `amv-gcs` (cli), its MAVLink client protocols and the flight figures.

    cli        the `amv-gcs` command line (thin: parsing, printing, exit codes), one module per group
    session    the I/O loop with one vehicle: socket, 1 Hz GCS HEARTBEAT, tlog recording, signing
    keys       MAVLink 2 signing key files (--key-file)
    links      connection URLs and UDP/TCP transports
    protocol   sans-IO client state machines: commands, mission upload/download/clear, parameters
    state      the vehicle's telemetry as the ground station sees it; PX4 mode names
    plan       QGroundControl .plan files <-> MISSION_ITEM_INT
    tlog       telemetry logs (.tlog) writer and reader
    flightlog  a flight record (the figures' columns) from a .tlog or an amv-sim folder
    plots      flight-record CSV and the paper's Figures 4-11
"""
