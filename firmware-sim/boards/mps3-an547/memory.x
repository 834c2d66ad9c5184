/* Memory map of the firmware on QEMU mps3-an547 (Cortex-M55 in the SSE-300 subsystem). The core
 * boots Secure with the SAU off: everything through the Secure aliases, no MPC or PPC set up
 * (the firmware runs privileged). cortex-m-rt's link.x includes this file.
 *
 * FLASH  code in the ITCM at its Secure alias 0x1000_0000 (512 KiB; INITSVTOR is 0, the ITCM's
 *        Non-secure alias, so the vector table is found there).
 * MODEL  the model partition: the SSE SRAM at 0x3100_0000, 4 MiB (QEMU: `-device
 *        loader,file=<blob>,addr=0x31000000,force-raw=on`); on a part, its flash or MRAM.
 * RAM    128 KiB of the DTCM at its Secure alias 0x3000_0000 (512 KiB there; 128 KiB is
 *        the budget).
 */
MEMORY
{
  FLASH : ORIGIN = 0x10000000, LENGTH = 512K
  MODEL : ORIGIN = 0x31000000, LENGTH = 4M
  RAM   : ORIGIN = 0x30000000, LENGTH = 128K
}

_model_start = ORIGIN(MODEL);
_model_end = ORIGIN(MODEL) + LENGTH(MODEL);
