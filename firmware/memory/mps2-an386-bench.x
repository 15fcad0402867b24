/* The bench binary: the application's RAM budget (the device, its stack
   painted and measured), but room in flash for the recorded frames it
   replays, which are test data, not part of the application. */
MEMORY
{
  FLASH : ORIGIN = 0x00000000, LENGTH = 256K
  RAM   : ORIGIN = 0x20000000, LENGTH = 32K
}
