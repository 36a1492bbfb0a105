# @package data
# data=scripted (default): the scripted experts' demos, one "operator" (python -m rcp_modules.data.collect)
operators: scripted
