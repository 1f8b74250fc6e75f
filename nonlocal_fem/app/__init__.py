"""The application: case files (:mod:`.case`), running a case (:mod:`.run`), the demo
(:mod:`.demo`) and the command line (:mod:`.cli`). Nothing else imports it.
"""
