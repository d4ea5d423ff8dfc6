"""`amv-companion`: the manipulation stack on a companion computer beside a PX4 flight controller.

    onboard        the sans-IO stack: routing, component 191's services, CLIK, the joint loop
    router         MAVLink routing with mavlink-router's rules
    fc_client      the flight controller's state (standard telemetry, TIMESYNC) and commands to it
    timesync       the clock offset to the flight controller (PX4's filter)
    offboard       PX4's offboard contract: stream, switch, loss handling
    mission_proxy  end-effector waypoints in the vehicle's mission, with NAV_DELAY placeholders for PX4
    servo          the arm's Dynamixel Protocol 2.0 servos through dynamixel-sdk
    impair         latency, jitter and loss on a link (test margin)
    scenario       the [fc_link] table of a scenario file
    main           the process: links, the servo bus, the clock

It reuses the autopilot's pure pieces (kinematics, CLIK, the joint law and their module shells,
the parameter declarations and service) and speaks only common.xml to the flight controller.
"""
