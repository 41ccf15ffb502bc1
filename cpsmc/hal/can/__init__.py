"""The CAN wire format and everything that speaks it: the cart's database and its
encoding (:mod:`.protocol`), the CAN cart backend (:mod:`.cart`), python-can's
``unix_datagram`` bus between local processes (:mod:`.unixbus`) and the virtual
cart that plays the cart's nodes (:mod:`.virtual_cart`). Nothing outside this
package imports the DBC's codes; the loop and the simulated cart know only the
enums of :mod:`cpsmc.hal.interface`.
"""
