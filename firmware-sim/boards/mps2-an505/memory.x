/* Memory map of the firmware on QEMU mps2-an505 (Cortex-M33 in the IoTKit subsystem). The core
 * boots Secure with the SAU off, so everything is accessed through the Secure aliases and no
 * MPC or PPC needs setting up (the firmware runs privileged). cortex-m-rt's link.x includes it.
 *
 * FLASH  code at the Secure alias of SSRAM-0, 0x1000_0000 (INITSVTOR): 256 KiB.
 * MODEL  the model partition: the rest of SSRAM-0's 4 MiB, 3.75 MiB (QEMU:
 *        `-device loader,file=<blob>,addr=0x10040000,force-raw=on`).
 * RAM    128 KiB of SSRAM-1 at its Secure alias 0x3800_0000 (4 MiB there; 128 KiB is the
 *        budget of a real part).
 */
MEMORY
{
  FLASH : ORIGIN = 0x10000000, LENGTH = 256K
  MODEL : ORIGIN = 0x10040000, LENGTH = 3840K
  RAM   : ORIGIN = 0x38000000, LENGTH = 128K
}

_model_start = ORIGIN(MODEL);
_model_end = ORIGIN(MODEL) + LENGTH(MODEL);
