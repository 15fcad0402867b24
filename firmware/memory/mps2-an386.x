/* QEMU mps2-an386 (Cortex-M4F). The board has 4 MiB at 0x0 and 4 MiB at
   0x2000_0000; the lengths here are the budget of the reference
   configuration, so that the linker refuses a build over it. */
MEMORY
{
  FLASH : ORIGIN = 0x00000000, LENGTH = 64K
  RAM   : ORIGIN = 0x20000000, LENGTH = 32K
}
