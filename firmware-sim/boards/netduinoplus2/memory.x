/* Memory map of the firmware on the STM32F405RG, as on the real part (QEMU netduinoplus2 maps the
 * same flash; it gives 192 KiB of SRAM where the part has 128 KiB plus 64 KiB of CCM, which
 * is left unused). cortex-m-rt's link.x includes this file.
 *
 * FLASH  code in flash sectors 0-4 (4 x 16 KiB + 64 KiB) at 0x0800_0000: 128 KiB.
 * MODEL  the model partition: sectors 5-11 (7 x 128 KiB) from 0x0802_0000, 896 KiB, flashed
 *        on their own (`probe-rs download --binary-format bin --base-address 0x08020000`;
 *        QEMU: `-device loader,file=<blob>,addr=0x08020000,force-raw=on`). Reflashing a
 *        policy erases only these sectors.
 * RAM    SRAM1 + SRAM2, 128 KiB at 0x2000_0000.
 */
MEMORY
{
  FLASH : ORIGIN = 0x08000000, LENGTH = 128K
  MODEL : ORIGIN = 0x08020000, LENGTH = 896K
  RAM   : ORIGIN = 0x20000000, LENGTH = 128K
}

_model_start = ORIGIN(MODEL);
_model_end = ORIGIN(MODEL) + LENGTH(MODEL);
