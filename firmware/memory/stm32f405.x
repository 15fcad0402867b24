/* STM32F405 (1 MiB flash at 0x0800_0000, 128 KiB SRAM1/2 at 0x2000_0000):
   sized to the same budget as the QEMU board. */
MEMORY
{
  FLASH : ORIGIN = 0x08000000, LENGTH = 64K
  RAM   : ORIGIN = 0x20000000, LENGTH = 32K
}
