"""SocketCAN error frames: the error classes (the frame's arbitration id) and the controller status
bits (data[1]), from linux/can/error.h (/usr/include/linux/can/error.h).

Shared by the host side (the driver core reads them) and the device side (the robot emulator sends
them), so that neither imports the other.
"""

CAN_ERR_CRTL = 0x004
CAN_ERR_BUSOFF = 0x040
CAN_ERR_RESTARTED = 0x100
CAN_ERR_CRTL_RX_WARNING = 0x04
CAN_ERR_CRTL_TX_WARNING = 0x08
CAN_ERR_CRTL_RX_PASSIVE = 0x10
CAN_ERR_CRTL_TX_PASSIVE = 0x20
CAN_ERR_CRTL_ACTIVE = 0x40
