# The HAL over CAN with the frames of hil/cart.dbc (cantools + python-can).
# Default: the run's own virtual cart, in real time, in a process of its own on
# a unix_datagram channel private to the run. A separate cart
# (hil/virtual_cart.py or a real one) on vcan0:
#   hal.can.interface=socketcan hal.can.channel=vcan0 hal.virtual_cart=false
defaults:
  - can_schema
  - /hal/sensor@sensor: default
  - /hal/fault@fault: none     # hal/fault=drop_5pct ... (conf/hal/fault/)
  - _self_
can:                        # virtual: the run's own private bus (to its cart's process, or python-can's virtual bus)
  interface: virtual
  channel: cpsmc
  bitrate: 500000
virtual_cart: true          # start the run's own virtual cart (virtual interface only)
virtual_cart_process: true  # in its own process (false: a thread here, sharing Python's GIL with the loop)
sensors: realistic          # the virtual cart's encoder and IMU
watchdog_s: 0.05            # cart: motors off after 50 ms without a valid command
track_limit_m: 2.0          # cart: emergency stop beyond |y| = 2 m
sensor_timeout_periods: 2   # controller: abort after more than 2 periods whose Sync the sensors did not answer
sync_wait: 0.5              # controller: wait at most half a period for the sensor frames
connect_timeout_s: 10       # controller: bring-up waits this long for the cart's heartbeat, session answer and first Sync answer
busy_wait: false            # controller: spin through each period (1 kHz on a VM; not with the cart in a thread)
dbc: null                   # null: hil/cart.dbc
session_reset: true         # a new session asks a virtual cart to return to x0 (a real cart ignores it)
# hal.realtime.priority / .cpu / .lock_memory: SCHED_FIFO, CPU pinning, mlockall (docs/tutorials/cart.md)
