# The HAL over CAN with the frames of hil/cart.dbc (cantools + python-can).
# Default: a virtual cart in this process on python-can's virtual bus, in
# real time. A separate cart (hil/virtual_cart.py or a real one) on vcan0:
#   hal.can.interface=socketcan hal.can.channel=vcan0 hal.virtual_cart=false
defaults:
  - can_schema
  - /hal/sensor@sensor: default
  - /hal/fault@fault: none     # hal/fault=drop_5pct ... (conf/hal/fault/)
  - _self_
can:
  interface: virtual
  channel: cpsmc
  bitrate: 500000
virtual_cart: true          # start a virtual cart here (virtual interface only)
sensors: realistic          # the virtual cart's encoder and IMU
watchdog_s: 0.05            # cart: motors off after 50 ms without a valid command
track_limit_m: 2.0          # cart: emergency stop beyond |y| = 2 m
sensor_timeout_periods: 2   # controller: abort after more than 2 periods whose Sync the sensors did not answer
sync_wait: 0.5              # controller: wait at most half a period for the sensor frames
connect_timeout_s: 10       # controller: bring-up waits this long for the cart's heartbeat, session answer and first Sync answer
busy_wait: false            # controller: spin through each period (1 kHz on a VM; cart in its own process)
dbc: null                   # null: hil/cart.dbc
session_reset: true         # a new session asks a virtual cart to return to x0 (a real cart ignores it)
# hal.realtime.priority / .cpu / .lock_memory: SCHED_FIFO, CPU pinning, mlockall (docs/tutorials/cart.md)
