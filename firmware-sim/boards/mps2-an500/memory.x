/* Memory map of the firmware, shared by the QEMU target (mps2-an500, the AN386 layout) and the budget it must
 * meet on a real part. cortex-m-rt's link.x includes this file.
 *
 * FLASH  code, read-only data and .data initialisers. 256 KiB: the firmware is built once
 *        and never grows with the model.
 * MODEL  the model partition: one blob, flashed on its own at ORIGIN(MODEL) (QEMU:
 *        `-device loader,file=<blob>,addr=0x00040000,force-raw=on`). Nothing is linked here.
 *        In QEMU it runs to the end of the 4 MiB ZBT SSRAM1 that mps2-an500 maps at 0, so
 *        f32 blobs of up to 3.75 MiB load; on a 1 MiB part it would be the 768 KiB after the
 *        code (e.g. STM32F4 sectors 6-11 at 0x08040000).
 * RAM    128 KiB, the budget of a real part, although QEMU has 4 MiB here: static arena,
 *        link buffers and the stack (at the top, growing down) must all fit, and do.
 */
MEMORY
{
  FLASH : ORIGIN = 0x00000000, LENGTH = 256K
  MODEL : ORIGIN = 0x00040000, LENGTH = 3840K
  RAM   : ORIGIN = 0x20000000, LENGTH = 128K
}

_model_start = ORIGIN(MODEL);
_model_end = ORIGIN(MODEL) + LENGTH(MODEL);
