"""Scripted experts, one module per task; the task registry (`lcdp.envs.TASKS`) names each one."""
