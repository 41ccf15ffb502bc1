"""The CAN wire format and everything that speaks it: the cart's database and its
encoding (:mod:`.protocol`), the CAN cart backend (:mod:`.cart`), python-can's
``unix_datagram`` bus between local processes (:mod:`.unixbus`), the virtual
cart that plays the cart's nodes (:mod:`.virtual_cart`) and where a run's own
virtual cart runs: its own process or a thread (:mod:`.cart_host`). Nothing outside this
package imports the DBC's codes; the loop and the simulated cart know only the
enums of :mod:`cpsmc.hal.interface`.
"""
